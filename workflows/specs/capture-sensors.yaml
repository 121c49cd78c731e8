name: capture-sensors
description: >
  Motion capture from body-worn sensors (seed appendix A.2): every sensor session of the
  dataset (ingested *.sensors.parquet, or simulated by `pdbv capture sensors synth`) has its
  motes' gains calibrated over the take, its frames localized from the pairwise readings in
  tasks of 2,500 frames (symmetrization, significantly symmetric landmarks, Isomap through
  Landmark MDS, a least-squares fit), the pieces joined into one track per mote and stood
  upright (SESSION.tracks.table, SQL table sensor_tracks, and SESSION.tracks.report, a picture), and, where motes sit on
  the joints, a motion (SESSION.sensed) that derive and imitate take like any other.
stages:
  calibration:
    stage: calibrate_sensor_session
    for_each: session
    inputs:
      session: dataset:sensor-readings?name=*  # ingested, or simulated by `pdbv capture sensors synth`
  localized:
    stage: localize_sensor_frames
    for_each: [session, calibration]
    frames_per_task: 2500
    inputs:
      session: dataset:sensor-readings?name=*  # ingested, or simulated by `pdbv capture sensors synth`
      calibration: calibration
  tracks:
    stage: assemble_sensor_tracks
    for_each: session
    inputs:
      session: dataset:sensor-readings?name=*  # ingested, or simulated by `pdbv capture sensors synth`
      tracks: localized
  sensed:
    stage: motion_from_sensor_tracks
    for_each: tracks
    inputs:
      tracks: tracks.table
