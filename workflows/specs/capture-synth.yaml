name: capture-synth
description: >
  Film every motion of the dataset with a synthetic calibrated rig into a capture session,
  with its calibration and ground truth (joint positions, occupancy). `pdbv capture synth`
  runs it on one motion; `pdbv demo` on one bundled take with a small rig.
stages:
  synth:
    stage: render_capture_session
    for_each: motion
    inputs:
      motion: dataset:motion
