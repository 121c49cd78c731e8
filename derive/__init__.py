"""Performance-Derived Behavior Vocabularies (Jenkins 2003, chapters 3-5).

Owns: segmentation (manual, z-function, kinematic centroid), time normalization,
spatio-temporal Isomap (sequentially segmented and continuous) and its baselines,
sweep-and-prune exemplar grouping, meta levels, eager evaluation and flowfield forward
models. Pure compute over arrays from ``ingest`` feature views; no catalog, no printing.
"""
