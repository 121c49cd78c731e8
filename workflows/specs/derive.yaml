name: derive
description: >
  Performance-derived behavior vocabulary, first half: segment every motion (kinematic
  centroid by default), embed all segments of the dataset as one stream with sequentially
  segmented ST-Isomap, group them into primitives (complete linkage; the seed preset:
  sweep-and-prune), derive meta levels,
  and draw it.
stages:
  segments:
    stage: segment_motion
    for_each: motion
    inputs:
      motion: dataset:motion
  embedding:
    stage: embed_segments
    inputs:
      motions: dataset:motion
      segments: segments
  groups:
    stage: group_segments
    inputs:
      embedding: embedding.embedding
      distances: embedding.distances
