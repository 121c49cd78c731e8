name: derive-manual
description: >
  The derive workflow on manual segmentations: each motion's <clip>.seg file (ingested with
  `pdbv ingest take.bvh take.seg`) gives its segments; then ST-Isomap, groups and meta levels.
stages:
  segments:
    stage: segment_manual
    for_each: [motion, seg]
    inputs:
      motion: dataset:motion
      seg: dataset:seg
  embedding:
    stage: embed_segments
    inputs:
      motions: dataset:motion
      segments: segments
    params:
      method: st-isomap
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
