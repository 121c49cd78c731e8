name: derive
description: >
  Performance-derived behavior vocabulary, first half: segment every motion (kinematic
  centroid by default), embed all segments of the dataset as one stream with sequentially
  segmented ST-Isomap, group them by sweep-and-prune into primitives, derive meta levels,
  and draw it.
stages:
  segments:
    stage: segment_motion
    for_each: motion
    inputs:
      motion: dataset:motion
    params:
      method: kinematic-centroid
      substructures: [right_arm, left_arm]
      tau: 0.1
      epsilon: 10
  embedding:
    stage: embed_segments
    inputs:
      motions: dataset:motion
      segments: segments
    params:
      method: st-isomap
      dofs: body
      length: 100
      n_neighbors: 5
      c_ctn: 10.0
      c_atn: 1.0
      n_components: 15
  groups:
    stage: group_segments
    inputs:
      embedding: embedding.embedding
      distances: embedding.distances
    params:
      c_sap: 0.01
      meta_levels: 3
