name: capture
description: >
  Markerless capture: silhouettes by background subtraction and voxel carving of every
  capture session of the dataset, in tasks of 30 frames (the voxel-to-pixel lookup table is
  built once per calibration and grid), then nonlinear spherical shells (a skeleton curve
  per frame, in the same batches) and model and motion capture: a kinematic model and its
  motion (BVH-exportable), and model-based tracking of a capsule body through every frame,
  limbs followed where they touch (SESSION.tracked: canonical joints; pdbv imitate takes it).
stages:
  table:
    stage: carving_lookup_table
    for_each: calibration
    inputs:
      calibration: dataset:json?name=*.calibration
  silhouettes:
    stage: extract_silhouettes
    for_each: [calibration, session]
    frames_per_task: 30
    inputs:
      calibration: dataset:json?name=*.calibration
      session: dataset:capture-session?name=*  # ingested or filmed by `pdbv capture synth`
  carve:
    stage: carve_volumes
    for_each: [silhouettes, table]
    inputs:
      silhouettes: silhouettes
      table: table
  volumes:
    stage: assemble_volumes
    for_each: session
    inputs:
      session: dataset:capture-session?name=*  # ingested or filmed by `pdbv capture synth`
      silhouettes: silhouettes
      volumes: carve
  curves:
    stage: skeleton_curves
    for_each: volumes
    inputs:
      volumes: carve
  captured:
    stage: capture_model_motion
    for_each: volumes
    inputs:
      volumes: volumes.volumes
      curves: curves.curves
  tracked:
    stage: track_model_motion
    for_each: volumes
    inputs:
      volumes: volumes.volumes
      curves: curves.curves
