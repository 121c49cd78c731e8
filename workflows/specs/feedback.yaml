name: feedback
description: >
  The feedback property (seed 5.2.5): synthesize motion from the dataset's vocabulary,
  derive a vocabulary from that motion with the same stages, and compare the two
  (number of primitives, matched primitives, transition structure).
stages:
  # f-prefixed like every stage here: `pdbv synthesize` writes synthesis-*.motion, and a
  # shared name would make "latest" flip between the two commands' results.
  fsynthesis:
    stage: synthesize_motion
    inputs:
      primitives: dataset:vocabulary?name=vocabulary.primitives
      transitions: dataset:vocabulary?name=vocabulary.transitions
      flowfields: dataset:vocabulary?name=vocabulary.flowfields
      motions: dataset:motion
    params:
      # Enough motion to derive a vocabulary from (the bundled takes are ~3,000 frames), and
      # never stopped short by a dead end: a new performance begins instead.
      frames: 5000
      restart: true
  fsegments:
    stage: segment_motion
    inputs:
      motion: fsynthesis.motion
  fembedding:
    stage: embed_segments
    inputs:
      motions: fsynthesis.motion
      segments: fsegments
  fgroups:
    stage: group_segments
    inputs:
      embedding: fembedding.embedding
      distances: fembedding.distances
  fvocabulary:
    stage: build_vocabulary
    inputs:
      motions: fsynthesis.motion
      segments: fsegments
      embedding: fembedding.embedding
      groups: fgroups.groups
  compare:
    stage: compare_vocabularies
    inputs:
      primitives: dataset:vocabulary?name=vocabulary.primitives
      transitions: dataset:vocabulary?name=vocabulary.transitions
      flowfields: dataset:vocabulary?name=vocabulary.flowfields
      derived_primitives: fvocabulary.primitives
      derived_transitions: fvocabulary.transitions
      derived_flowfields: fvocabulary.flowfields
