name: ingest
description: >
  Normalize source files (BVH, DeepMimic clips) into motion artifacts: metres, unit
  quaternions, optional resampling, DOF selection and canonical joint names.
stages:
  motion:
    stage: normalize_source
    for_each: source
    inputs:
      source: files
