name: demo
description: >
  Joint-angle features of every motion in the dataset, a per-clip summary table
  (queryable as motion_summary) and a z-function report picture.
stages:
  features:
    stage: joint_features
    for_each: motion
    inputs:
      motion: dataset:motion
    retries: 1
  summary:
    stage: motion_summary
    inputs:
      features: features
  report:
    stage: feature_report
    inputs:
      features: features
