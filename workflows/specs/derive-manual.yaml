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
  groups:
    stage: group_segments
    inputs:
      embedding: embedding.embedding
      distances: embedding.distances
