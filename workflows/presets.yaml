# Named parameter sets, keyed by stage function: `pdbv run WORKFLOW --preset NAME` applies
# one to every stage of the workflow that runs that function (before any --set, which wins).
seed:
  # The dissertation's exact configuration (Jenkins 2003, ch. 4-5; ../shared/ALGORITHMS.md):
  # kinematic-centroid segments (right arm, then left arm), time-normalised to l = 100,
  # joint angles compared, sequentially segmented ST-Isomap with K = 5 (the nearest,
  # whatever their takes), c_ctn = 10, c_atn = 1 and 15 dimensions,
  # sweep-and-prune at c_sap = 0.01 of the bounding-box diagonal, meta levels by
  # iterated ST-Isomap with c_ctn = 30, c_atn = 500 and 5 dimensions. Stated in full so
  # that it stays the seed's when the defaults move.
  segment_motion:
    method: kinematic-centroid
    substructures: [right_arm, left_arm]
    tau: 0.1
    epsilon: 10
  embed_segments:
    method: st-isomap
    features: angles
    length: 100
    balance_posture: false
    n_neighbors: 5
    max_neighbors_per_clip: null
    c_ctn: 10.0
    c_atn: 1.0
    n_components: 15
  group_segments:
    method: sweep-and-prune
    c_sap: 0.01
    meta_method: st-isomap
    meta_components: 5
    meta_c_ctn: 30.0
    meta_c_atn: 500.0
  # Sequentially continuous ST-Isomap (3.3.4): the K nearest frames wherever they are, and
  # the K nearest nontrivial neighbours as CTNs at c_ctn = 10.
  embed_frames:
    n_neighbors: 5
    max_neighbors_per_clip: null
    ctn_neighbors: null
    c_ctn: 10.0
    c_atn: 1.0
    window: 5
    eps_tv: 15
    n_components: 15
  # Appendix A.2's sensor localization: each frame alone (no gains calibrated over the
  # take), min(D, D^T), significantly symmetric motes as Landmark-MDS landmarks over the
  # K = N - 1 Isomap graph, no imputation and no least-squares fit.
  calibrate_sensor_session:
    calibrate_gains: false
  localize_sensor_frames:
    calibrate_gains: false
    impute_iterations: 0
    refine_iterations: 0
