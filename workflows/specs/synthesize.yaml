name: synthesize
description: >
  Synthesize a motion from the dataset's vocabulary (flowfield forward models with a
  random-walk arbitrator, or concatenation of eagerly evaluated trajectories).
stages:
  synthesis:
    stage: synthesize_motion
    inputs:
      primitives: dataset:vocabulary?name=vocabulary.primitives
      transitions: dataset:vocabulary?name=vocabulary.transitions
      flowfields: dataset:vocabulary?name=vocabulary.flowfields
      motions: dataset:motion
