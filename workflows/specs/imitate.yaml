name: imitate
description: >
  Track every motion of the dataset with the pybullet DeepMimic humanoid (headless):
  rollouts, performed motions, FrameTransform MCAPs and filmstrips. `pdbv imitate` runs
  it on one motion.
stages:
  imitate:
    stage: imitate_motion
    for_each: motion
    inputs:
      motion: dataset:motion
