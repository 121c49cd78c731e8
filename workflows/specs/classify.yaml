name: classify
description: >
  Classify and encode every motion of the dataset with its vocabulary (seed 6.2): the
  winning primitive of each decision interval, the controller string, the encoded
  trajectory, and the activity label the winners' exemplars carry. `pdbv classify`
  runs it on one motion.
stages:
  classify:
    stage: classify_motion
    for_each: motion
    inputs:
      primitives: dataset:vocabulary?name=vocabulary.primitives
      flowfields: dataset:vocabulary?name=vocabulary.flowfields
      exemplars: dataset:vocabulary?name=vocabulary.exemplars
      motion: dataset:motion
      motions: dataset:motion
