name: pdbv
description: >
  Performance-derived behavior vocabulary from a dataset of BVH motions: normalize ->
  segment (kinematic centroid) -> sequentially segmented ST-Isomap -> sweep-and-prune
  primitives -> meta levels -> eager evaluation and flowfields -> vocabulary, with pictures.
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
    params:
      # Coarser than the seed's 0.01 (the library default): on the three bundled 131_0x takes
      # 0.01 makes each of the 38 segments its own primitive (measured 2026-12-15), 0.05 gives
      # 10 primitives, the largest of 29 exemplars. Chosen on those takes, not held out: issue #17 replaces it
      # with a value chosen by leave-one-style-out.
      c_sap: 0.05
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
