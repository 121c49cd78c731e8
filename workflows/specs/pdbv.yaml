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
    params:
      units: auto
      dofs: full
  segments:
    stage: segment_motion
    for_each: motion
    inputs:
      motion: motion
    params:
      method: kinematic-centroid
      substructures: [right_arm, left_arm]
      tau: 0.1
      epsilon: 10
  embedding:
    stage: embed_segments
    inputs:
      motions: motion
      segments: segments
    params:
      method: st-isomap
      dofs: body
      length: 100
      n_components: 15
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
      meta_levels: 3
  vocabulary:
    stage: build_vocabulary
    inputs:
      motions: motion
      segments: segments
      embedding: embedding.embedding
      groups: groups.groups
    params:
      n_samples: 30
      method: shepard
