name: pdbv
description: >
  Performance-derived behavior vocabulary from a dataset of BVH motions: normalize ->
  segment (kinematic centroid) -> sequentially segmented ST-Isomap -> complete-linkage
  primitives (the seed preset: sweep-and-prune) -> meta levels -> eager evaluation and
  flowfields -> vocabulary, with pictures.
stages:
  motion:
    stage: normalize_source
    for_each: source
    inputs:
      source: dataset:bvh
  segments:
    stage: segment_motion
    for_each: motion
    inputs:
      motion: motion
  embedding:
    stage: embed_segments
    inputs:
      motions: motion
      segments: segments
  groups:
    stage: group_segments
    inputs:
      embedding: embedding.embedding
      distances: embedding.distances
  vocabulary:
    stage: build_vocabulary
    inputs:
      motions: motion
      segments: segments
      embedding: embedding.embedding
      groups: groups.groups
  evaluation:
    stage: evaluate_vocabulary
    inputs:
      motions: motion
      segments: segments
      embedding: embedding.embedding
      groups: groups.groups
