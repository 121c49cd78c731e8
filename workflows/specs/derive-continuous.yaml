name: derive-continuous
description: >
  Sequentially continuous ST-Isomap over every frame of the dataset (temporal windows,
  K nearest nontrivial neighbours, Landmark MDS above 3,000 frames).
stages:
  frames:
    stage: embed_frames
    inputs:
      motions: dataset:motion
