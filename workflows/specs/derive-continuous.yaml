name: derive-continuous
description: >
  Sequentially continuous ST-Isomap over every frame of the dataset (temporal windows,
  each frame linked to the nearest frame of each of K takes and to its adjacent frames;
  --preset seed: the K nearest frames and K nearest nontrivial neighbours; Landmark MDS
  above 3,000 frames).
stages:
  frames:
    stage: embed_frames
    inputs:
      motions: dataset:motion
