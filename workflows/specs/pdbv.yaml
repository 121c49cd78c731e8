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
      # The scale read from the data (the best-separated grouping by silhouette; see
      # derive.grouping.choose_sap_scale), not a fixed fraction: the seed's 0.01 makes every
      # bundled 131_0x segment its own primitive, and a fixed 0.05 left 2 primitives for 106
      # locomotion takes. Held out by style (benchmarks/vocabulary_quality.py) it classifies
      # and groups better than either; `--preset seed` gives the seed's 0.01.
      c_sap: auto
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
