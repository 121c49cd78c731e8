name: evaluate
description: >
  Score a dataset's vocabulary (from the pdbv or derive workflow) against its takes'
  manifest labels: primitive and meta-level purity, ARI and cross-style sharing beside PCA
  and spatial-Isomap baselines at the same group count, and classification of takes in
  unseen styles beside the majority label and 1-NN on PCA. `pdbv evaluate` runs it.
stages:
  evaluation:
    stage: evaluate_vocabulary
    inputs:
      motions: dataset:motion
      segments: dataset:segments?name=*.segments
      embedding: dataset:embedding?name=embedding.embedding
      groups: dataset:groups?name=groups.groups
