"""Derive I: segmentation, time normalization, (ST-)Isomap, sweep-and-prune, meta levels."""

from __future__ import annotations

import numpy as np
import pytest

from pdbv.derive.errors import DeriveError
from pdbv.derive.grouping import (
    MetaLevels,
    TransitionCommunities,
    adjusted_rand_index,
    louvain,
    modularity,
    nearest_in_other_groups,
    sap_epsilon,
    sweep_and_prune,
    transition_model,
    weighted_purity,
)
from pdbv.derive.isomap import (
    ContinuousSTIsomap,
    PCAEmbedding,
    SegmentedSTIsomap,
    SpatialIsomap,
    classical_mds,
    knn,
    knn_from_distances,
    knn_per_clip,
    landmark_mds,
    link_components,
    maxmin_landmarks,
    nontrivial_neighbors,
    pairwise_distances,
    segmented_ctn,
    symmetric_graph,
    temporal_windows,
)
from pdbv.derive.segmentation import (
    Interval,
    KinematicCentroidParams,
    ZFunctionParams,
    segment_kinematic_centroid,
    segment_manual,
    segment_zfunction,
)
from pdbv.derive.synthetic import abc_stream
from pdbv.derive.timenorm import time_normalize


def abc_segments(seed: int, **kw):
    angles, _, intervals, truth = abc_stream(seed=seed, **kw)
    X = np.vstack([time_normalize(angles[a:b], [Interval("s", 0, b - a)], 20)[0] for _, a, b in intervals])
    clips = np.array([c for c, _, _ in intervals])
    return X, clips, truth


def test_st_isomap_recovers_abc_structure_where_spatial_isomap_and_pca_do_not():
    """Distal correspondence + proximal disambiguation (seed 3.3): A, B, C are each found whole."""
    st_scores, iso_scores, pca_scores = [], [], []
    for seed in range(6):
        X, clips, truth = abc_segments(seed, n_cycles=60, amplitude=(0.3, 2.0), jitter=0.02)
        Y = SegmentedSTIsomap(n_neighbors=6, c_ctn=100, c_atn=1).fit_transform(X, clips)
        st_scores.append(adjusted_rand_index(sweep_and_prune(Y, sap_epsilon(Y, 0.1)), truth))
        Yi = SpatialIsomap(n_neighbors=6).fit_transform(X)
        iso_scores.append(adjusted_rand_index(sweep_and_prune(Yi, sap_epsilon(Yi, 0.1)), truth))
        Yp = PCAEmbedding().fit_transform(X)
        pca_scores.append(adjusted_rand_index(sweep_and_prune(Yp, sap_epsilon(Yp, 0.1)), truth))
    assert sum(s == 1.0 for s in st_scores) >= 4, st_scores  # exact recovery on most seeds
    assert min(st_scores) > 0.9, st_scores
    # The baselines merge or shatter the primitives on most seeds (measured: spatial Isomap
    # 0 of 6, PCA 2 of 6 exact).
    assert np.mean(iso_scores) < 0.5 and np.mean(pca_scores) < 0.5, (iso_scores, pca_scores)
    assert np.mean(st_scores) > np.mean(pca_scores) + 0.4


def test_sctn_pairs_follow_the_definition():
    # nbhd(0) = {2}, nbhd(1) = {3}: 0 and 2 are SCTN because 1 = 0+1 and 3 = 2+1 are neighbours.
    neighbors = np.array([[2], [3], [0], [1], [0]])
    clips = np.array([0, 0, 0, 0, 1])
    assert segmented_ctn(neighbors, clips).tolist() == [[0, 2]]
    # Across a clip boundary there is no "next" segment.
    assert segmented_ctn(neighbors, np.array([0, 1, 0, 1, 2])).tolist() == []


def test_ctn_components_collapse_under_shortest_paths():
    X, clips, truth = abc_segments(2, n_cycles=20, amplitude=(0.5, 2.0), jitter=0.02)
    model = SegmentedSTIsomap(n_neighbors=6, c_ctn=1000).fit(X, clips)
    pairs = model.ctn_pairs_
    assert len(pairs) and np.all(truth[pairs[:, 0]] == truth[pairs[:, 1]])  # no false correspondences
    D = model.dist_matrix_
    ctn_d = D[pairs[:, 0], pairs[:, 1]]
    assert np.median(ctn_d) < 0.05 * np.median(pairwise_distances(X)[pairs[:, 0], pairs[:, 1]])
    assert model.residual_variance_ < 0.5 and model.n_graph_components_ == 1


def test_knn_matches_brute_force_and_rejects_k_ge_n():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(300, 40))
    i1, d1 = knn(X, 7, block=64)
    i2, d2 = knn_from_distances(pairwise_distances(X), 7)
    assert (i1 == i2).all() and np.allclose(d1, d2)
    with pytest.raises(DeriveError, match="smaller than the number of points"):
        knn(X[:5], 5)


def _nearest_per_clip(D: np.ndarray, k: int, clips: np.ndarray, per_clip: int) -> list[list[int]]:
    """Brute force: each row's nearest, skipping a row once ``per_clip`` nearer ones of its
    clip were taken."""
    rows = []
    for i, d in enumerate(D):
        taken: dict = {}
        row = []
        for j in np.argsort(np.where(np.arange(len(d)) == i, np.inf, d), kind="stable")[:-1]:
            if taken.get(clips[j], 0) < per_clip:
                taken[clips[j]] = taken.get(clips[j], 0) + 1
                row.append(int(j))
                if len(row) == k:
                    break
        rows.append(row)
    return rows


def test_knn_per_clip_takes_the_nearest_of_each_clip_up_to_its_cap():
    rng = np.random.default_rng(0)
    # Scattered clips (the candidates of the first search suffice), then clips each a tight
    # cluster (every row's first candidates are its own clip's: the row is read in full).
    scattered = rng.normal(size=(300, 4)), rng.integers(0, 20, 300)
    clustered = (np.concatenate([rng.normal(c, 0.01, size=(30, 2)) for c in range(10)]),
                 np.repeat(np.arange(10), 30))
    for X, clips in (scattered, clustered):
        for per_clip in (1, 2, 3):
            idx, dist = knn_per_clip(X, 5, clips, per_clip)
            D = pairwise_distances(X)
            assert idx.tolist() == _nearest_per_clip(D, 5, clips, per_clip)
            assert np.allclose(dist, np.take_along_axis(D, idx, 1))
            assert max(np.bincount(row).max() for row in clips[idx]) <= per_clip
    X, clips = clustered
    assert (np.sort(clips[knn_per_clip(X, 5, clips, 1)[0]], axis=1) != np.sort(clips[knn(X, 5)[0]], axis=1)).any()
    # Three clips for five neighbours: one of each, then the nearest of the rest.
    idx, dist = knn_per_clip(X[:90], 5, np.array(["b", None, "a"], dtype=object)[clips[:90]], 1)  # any hashable names
    D = pairwise_distances(X[:90])
    for i, row in enumerate(idx):
        own, others = [j for j in row if clips[j] == clips[i]], [j for j in row if clips[j] != clips[i]]
        assert sorted(set(clips[others].tolist())) == sorted({0, 1, 2} - {clips[i]}) and len(others) == 2
        assert len(own) == 3 and set(own) == set(np.argsort(np.where(clips[:90] == clips[i], D[i], np.inf))[1:4])
    assert (np.diff(dist, axis=1) >= 0).all()


def test_st_isomap_caps_neighbours_per_take_and_keeps_the_plain_nearest_for_the_meta_levels():
    rng = np.random.default_rng(3)
    # Eight takes, each repeating one movement (a walk's steps): its segments lie near each other.
    X = np.concatenate([t % 4 + rng.normal(0, 0.3, size=6) + rng.normal(0, 0.05, size=(12, 6)) for t in range(8)])
    clips = np.repeat(np.arange(8), 12)
    plain = SegmentedSTIsomap(keep_neighbors=8, max_neighbors_per_clip=None).fit(X, clips)
    capped = SegmentedSTIsomap(keep_neighbors=8).fit(X, clips)  # the default: one neighbour per take
    assert max(np.bincount(row).max() for row in clips[capped.neighbors_]) == 1
    assert (clips[plain.neighbors_] == clips[:, None]).mean() > 0.5  # uncapped, a take's own fill its neighbourhoods
    assert (capped.kept_neighbors_ == plain.kept_neighbors_).all()
    spatial = SpatialIsomap(max_neighbors_per_clip=2).fit(X, clips)
    assert max(np.bincount(row).max() for row in clips[spatial.neighbors_]) <= 2
    assert (SpatialIsomap(max_neighbors_per_clip=2).fit(X).neighbors_ == SpatialIsomap().fit(X).neighbors_).all()


def test_classical_mds_recovers_euclidean_configuration():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(600, 3)) * [5, 2, 1]
    Y, w = classical_mds(pairwise_distances(P), 3)
    assert np.allclose(pairwise_distances(Y), pairwise_distances(P), atol=1e-6)
    assert w[0] > w[1] > w[2] > 0


def test_landmark_mds_matches_exact_mds():
    rng = np.random.default_rng(2)
    P = np.cumsum(rng.normal(size=(1500, 4)), axis=0)
    D = pairwise_distances(P)
    rows = np.repeat(np.arange(len(P)), 8)
    idx, dist = knn(P, 8)
    graph, _, _ = link_components(symmetric_graph(len(P), rows, idx.ravel(), dist.ravel()), X=P)
    lm, lmd = maxmin_landmarks(graph, 150, seed=0)
    assert len(set(lm.tolist())) == 150
    Yl, _ = landmark_mds(lmd, lm, 3)
    from scipy.sparse.csgraph import dijkstra

    Ye, _ = classical_mds(dijkstra(graph, directed=False), 3)
    for k in range(2):
        assert abs(np.corrcoef(Yl[:, k], Ye[:, k])[0, 1]) > 0.99
    # The landmark embedding keeps the exact one's pairwise distances (a subset of 300 points).
    sub = np.arange(0, len(P), 5)
    assert np.corrcoef(pairwise_distances(Yl[sub]).ravel(), pairwise_distances(Ye[sub]).ravel())[0, 1] > 0.99
    assert np.corrcoef(pairwise_distances(Ye[sub]).ravel(), D[np.ix_(sub, sub)].ravel())[0, 1] > 0.9


def test_disconnected_spatial_isomap_is_linked_or_separated_never_nan():
    rng = np.random.default_rng(3)
    X = np.vstack([rng.normal(size=(60, 5)), rng.normal(size=(60, 5)) + 100.0])
    linked = SpatialIsomap(n_neighbors=5, n_components=3).fit(X)
    assert linked.n_graph_components_ == 2 and len(linked.linked_edges_) == 1
    three = SpatialIsomap(n_neighbors=5, n_components=3).fit(np.vstack([X, rng.normal(size=(60, 5)) - 100.0]))
    assert three.n_graph_components_ == 3 and len(three.linked_edges_) == 3  # every pair of components
    assert np.isfinite(linked.embedding_).all()
    separate = SpatialIsomap(n_neighbors=5, n_components=3, components="separate").fit(X)
    assert separate.n_graph_components_ == 2 and np.isfinite(separate.embedding_).all()
    labels = sweep_and_prune(separate.embedding_, sap_epsilon(separate.embedding_, 0.05))
    assert adjusted_rand_index(labels, np.repeat([0, 1], 60)) == 1.0


def test_st_isomap_over_several_clips_reports_components():
    X, clips, _ = abc_segments(0, n_cycles=6, n_clips=3, amplitude=(0.5, 2.0))
    model = SegmentedSTIsomap(n_neighbors=3).fit(X, clips)
    # Three clips, linked into one graph by their common temporal neighbours (no ATN crosses clips).
    assert model.n_graph_components_ == 1 and np.isfinite(model.embedding_).all()
    atn = model.atn_pairs_
    assert np.all(clips[atn[:, 0]] == clips[atn[:, 1]])  # no ATN across clips


@pytest.mark.parametrize("bad, match", [
    (np.zeros((3, 4)), "need more segments than neighbours"),
    (np.full((20, 4), np.nan), "NaN"),
    (np.zeros(10), "2-D"),
])
def test_bad_input_to_embeddings(bad, match):
    with pytest.raises(DeriveError, match=match):
        SegmentedSTIsomap(n_neighbors=5).fit(bad)


def test_motionless_input_does_not_produce_garbage():
    X = np.zeros((30, 6))
    model = SegmentedSTIsomap(n_neighbors=4).fit(X)
    assert np.isfinite(model.embedding_).all() and np.allclose(model.embedding_, 0)
    labels = sweep_and_prune(model.embedding_, sap_epsilon(model.embedding_, 0.01))
    assert labels.max() == 0  # one group, not N


def test_sweep_and_prune_splits_on_gaps_in_any_axis_and_repeats():
    Y = np.array([[0, 0], [0.1, 0], [0.2, 5], [0.3, 5.1], [10, 0], [10.1, 5]])
    labels = sweep_and_prune(Y, 1.0)
    assert labels.tolist() == [0, 0, 1, 1, 2, 3]
    assert sap_epsilon(Y, 0.01) == pytest.approx(0.01 * np.hypot(10.1, 5.1))
    assert sap_epsilon(Y, eps=0.3) == 0.3


def test_transition_model_counts_only_within_clips():
    labels = np.array([0, 1, 2, 0, 1, 0, 1])
    clips = np.array([0, 0, 0, 0, 0, 1, 1])
    tm = transition_model(labels, clips)
    assert tm.counts.tolist() == [[0, 3, 0], [0, 0, 1], [1, 0, 0]]
    assert np.allclose(tm.probabilities.sum(axis=1), 1.0)
    assert np.allclose(tm.initial, [3 / 7, 3 / 7, 1 / 7])


def test_meta_levels_keep_groups_whole_and_report_convergence():
    X, clips, truth = abc_segments(2, n_cycles=20, amplitude=(0.5, 2.0), jitter=0.02)
    Y = SegmentedSTIsomap(n_neighbors=6, c_ctn=100).fit_transform(X, clips)
    labels = sweep_and_prune(Y, sap_epsilon(Y, 0.02))
    meta = MetaLevels(n_levels=3).fit(Y, labels, clips)
    previous = labels
    for level in meta.levels_:
        for g in np.unique(previous):  # every lower group falls entirely in one upper group
            assert len(np.unique(level.labels[previous == g])) == 1
        assert level.n_groups <= len(np.unique(previous))
        previous = level.labels
    assert meta.levels_[-1].converged == meta.converged_


def test_meta_levels_with_landmarks_find_the_exact_levels_groups():
    X, clips, truth = abc_segments(2, n_cycles=20, amplitude=(0.5, 2.0), jitter=0.02)
    Y = SegmentedSTIsomap(n_neighbors=6, c_ctn=100).fit_transform(X, clips)
    labels = sweep_and_prune(Y, sap_epsilon(Y, 0.02))
    exact = MetaLevels(n_levels=2, landmarks=None).fit(Y, labels, clips)
    # 120 segments, above exact_max: Landmark MDS from 30 MaxMin landmarks
    approx = MetaLevels(n_levels=2, landmarks=30, exact_max=len(Y) - 1).fit(Y, labels, clips)
    assert not np.allclose(np.abs(approx.levels_[0].embedding), np.abs(exact.levels_[0].embedding))
    for a, b in zip(exact.levels_, approx.levels_, strict=False):
        assert adjusted_rand_index(a.labels, b.labels) > 0.8
        for g in np.unique(labels):  # groups stay whole with landmarks too
            assert len(np.unique(b.labels[labels == g])) == 1


def test_time_normalization_shapes_and_values():
    t = np.linspace(0, 1, 50)
    values = np.stack([np.sin(2 * np.pi * t), t], axis=1)
    matrix, names = time_normalize(values, [Interval("c", 0, 25), Interval("c", 25, 50)], 10, ["a", "b"])
    assert matrix.shape == (2, 20) and names[:3] == ["a@0", "b@0", "a@1"]
    assert matrix[0, 0] == pytest.approx(values[0, 0]) and matrix[1, -1] == pytest.approx(values[49, 1])
    with pytest.raises(DeriveError, match="1 frame"):
        time_normalize(values, [Interval("c", 3, 4)], 10)


def test_zfunction_segmentation_finds_pauses():
    rate = 60.0
    t = np.arange(0, 6, 1 / rate)
    # Three strokes separated by stillness.
    motion = np.where((t % 2) < 1.0, np.sin(np.pi * (t % 2)) ** 2, 0.0)
    angles = np.stack([np.cumsum(motion) / rate, np.zeros_like(t)], axis=1)
    intervals, z, threshold = segment_zfunction("c", angles, rate, ZFunctionParams(lowpass_hz=5.0))
    assert 5 <= len(intervals) <= 7 and threshold == pytest.approx(2 * z.mean())
    assert intervals[0].start == 0 and intervals[-1].end == len(t)
    still, _, _ = segment_zfunction("still", np.zeros((100, 3)), rate)
    assert [(iv.start, iv.end) for iv in still] == [(0, 100)]
    with pytest.raises(DeriveError, match="NaN"):
        segment_zfunction("nan", np.full((50, 2), np.nan), rate)


def test_kinematic_centroid_segmentation_places_boundaries_at_swing_ends():
    rate = 30.0
    n = 300
    t = np.arange(n)
    swing = 0.4 * np.abs(np.sin(np.pi * t / 60))  # out (frames 0-30) and back (30-60), repeated
    shoulder = np.zeros((n, 3))
    elbow = np.stack([swing, np.zeros(n), np.zeros(n)], axis=1)
    wrist = 2 * elbow
    pos = {"right_shoulder": shoulder, "right_elbow": elbow, "right_wrist": wrist}
    params = KinematicCentroidParams(substructures=["right_arm"], tau=0.1, epsilon=10)
    intervals = segment_kinematic_centroid("c", pos, rate, params)
    cuts = [iv.start for iv in intervals[1:]]
    # A boundary ends every swing: at each extreme out (frames 30, 90, ...) and back at rest (60, ...).
    assert cuts == list(range(30, n, 30))
    with pytest.raises(DeriveError, match="needs joints"):
        segment_kinematic_centroid("c", pos, rate, KinematicCentroidParams(substructures=["left_arm"]))


def test_kinematic_centroid_default_cuts_a_real_walk_into_steps():
    """CMU 131_02 (start, walk, stop): its arms hardly swing, so the seed's two arm passes
    leave the walk in one 6-second segment; the legs' passes cut it step by step."""
    from pdbv.ingest import (
        NormalizeParams,
        bvh_to_motion,
        canonical_joint_positions,
        normalize,
        parse_bvh,
    )
    from pdbv.ingest.samples import sample_paths

    path = next(p for p in sample_paths() if p.name == "131_02.bvh")
    motion = normalize(bvh_to_motion(parse_bvh(path.read_bytes(), source=str(path))), NormalizeParams())
    pos, rate = canonical_joint_positions(motion), motion.frame_rate
    arms = segment_kinematic_centroid("c", pos, rate, KinematicCentroidParams(substructures=["right_arm", "left_arm"]))
    limbs = segment_kinematic_centroid("c", pos, rate)
    assert KinematicCentroidParams().substructures == ["right_arm", "left_arm", "right_leg", "left_leg"]
    assert max(iv.length for iv in arms) / rate > 5.0  # measured 6.2 s
    assert max(iv.length for iv in limbs) / rate < 1.5  # measured 1.0 s: a step and its pause
    assert len(limbs) >= 3 * len(arms)  # measured 23 against 6
    assert limbs[0].start == 0 and limbs[-1].end == motion.n_frames


def test_manual_segments_checked_against_clip():
    from pdbv.ingest import Segment

    assert segment_manual("c", 100, [Segment(0, 50), Segment(50, 100)])[1] == Interval("c", 50, 100)
    with pytest.raises(DeriveError, match="past"):
        segment_manual("c", 80, [Segment(0, 90)])


def test_continuous_st_isomap_exact_and_landmark():
    angles, clip_of_frame, intervals, truth = abc_stream(n_cycles=8, frames_per_segment=30, amplitude=(0.5, 2.0),
                                                          jitter=0.02, seed=4)
    frame_truth = np.concatenate([np.full(b - a, t) for (_, a, b), t in zip(intervals, truth, strict=True)])
    seed_graph = {"max_neighbors_per_clip": None, "ctn_neighbors": None}  # one clip: KNTN are what links cycles
    exact = ContinuousSTIsomap(n_neighbors=5, n_components=5, window=4, eps_tv=10, exact_max=10_000,
                               **seed_graph).fit(angles, clip_of_frame)
    assert exact.dist_matrix_ is not None and np.isfinite(exact.embedding_).all()
    assert len(exact.ctn_pairs_) > 0
    # KNTN never pairs a frame with its own temporal vicinity.
    p = exact.ctn_pairs_
    assert np.all(np.abs(p[:, 0] - p[:, 1]) >= 10)
    lm = ContinuousSTIsomap(n_neighbors=5, n_components=5, window=4, eps_tv=10, landmarks=120, exact_max=100,
                            **seed_graph).fit(angles, clip_of_frame)
    assert lm.dist_matrix_ is None and lm.landmark_distances_.shape == (120, len(angles))
    for k in range(2):
        assert abs(np.corrcoef(lm.embedding_[:, k], exact.embedding_[:, k])[0, 1]) > 0.95
    # Each frame's nearest frame outside its own temporal vicinity performs the same segment
    # kind (measured 0.994; chance is 0.35).
    dist = pairwise_distances(exact.embedding_)
    frames = np.arange(len(dist))
    dist[np.abs(frames[:, None] - frames[None, :]) < 10] = np.inf
    assert (frame_truth[dist.argmin(axis=1)] == frame_truth).mean() > 0.9


def test_continuous_st_isomap_links_each_frame_to_other_takes_by_default():
    angles, clip_of_frame, intervals, truth = abc_stream(n_cycles=3, frames_per_segment=30, amplitude=(0.5, 2.0),
                                                          jitter=0.02, n_clips=6, seed=4)
    frame_truth = np.concatenate([np.full(b - a, t) for (_, a, b), t in zip(intervals, truth, strict=True)])
    model = ContinuousSTIsomap(n_components=5, window=4, eps_tv=10).fit(angles, clip_of_frame)
    assert len(model.ctn_pairs_) == 0
    g = model.graph_.tocoo()
    other = clip_of_frame[g.row] != clip_of_frame[g.col]
    takes_linked = [len(set(clip_of_frame[g.col[other & (g.row == i)]].tolist())) for i in range(len(angles))]
    assert min(takes_linked) >= 4  # K = 5 neighbours from 5 takes, one of them the frame's own
    dist = pairwise_distances(model.embedding_)
    dist[clip_of_frame[:, None] == clip_of_frame[None, :]] = np.inf
    assert (frame_truth[dist.argmin(axis=1)] == frame_truth).mean() > 0.9
    with pytest.raises(DeriveError, match="ctn_neighbors"):
        ContinuousSTIsomap(ctn_neighbors=-1).fit(angles, clip_of_frame)


def test_temporal_windows_clamp_at_clip_ends():
    X = np.arange(10, dtype=float)[:, None]
    clips = np.array([0] * 5 + [1] * 5)
    W = temporal_windows(X, clips, 1)
    assert W[0].tolist() == [0, 0, 1] and W[4].tolist() == [3, 4, 4] and W[5].tolist() == [5, 5, 6]


def test_nontrivial_neighbours_drop_temporal_vicinity_matches():
    clips = np.zeros(40, dtype=int)
    cand = np.array([[1, 2, 20, 21, 30]] + [[0, 1, 2, 3, 4]] * 39)
    dist = np.array([[0.1, 0.2, 0.3, 0.35, 0.5]] + [[1, 1, 1, 1, 1]] * 39, dtype=float)
    pairs, _ = nontrivial_neighbors(cand[:1], dist[:1], clips, 2, eps_tv=5)
    # 1 and 2 are in 0's own vicinity; 21 is trivial next to the closer 20; so 20 and 30.
    assert pairs.tolist() == [[0, 20], [0, 30]]


def test_purity_and_ari():
    assert weighted_purity(np.array([0, 0, 1, 1]), np.array([5, 5, 6, 7])) == 0.75
    assert adjusted_rand_index(np.array([0, 0, 1, 1]), np.array([1, 1, 0, 0])) == 1.0
    assert abs(adjusted_rand_index(np.array([0, 1, 0, 1]), np.array([0, 0, 1, 1]))) < 0.6


def test_clip_shorter_than_a_window_is_clamped_not_an_error():
    rng = np.random.default_rng(5)
    X = np.cumsum(rng.normal(size=(203, 4)), axis=0)
    clips = np.array([0] * 100 + [1] * 3 + [2] * 100)  # the middle clip is shorter than the window
    model = ContinuousSTIsomap(n_neighbors=4, n_components=3, window=5, eps_tv=5).fit(X, clips)
    assert np.isfinite(model.embedding_).all()
    W = temporal_windows(X, clips, 5)
    assert np.array_equal(W[100].reshape(11, 4)[0], X[100]) and np.array_equal(W[102].reshape(11, 4)[-1], X[102])


def test_estimators_share_an_interface_and_validate_components():
    from pdbv.derive.isomap import PCAEmbedding, SpatialIsomap

    X, clips, _ = abc_segments(0, n_cycles=4, n_clips=2, amplitude=(0.5, 2.0))
    for model in (PCAEmbedding(n_components=3), SpatialIsomap(n_neighbors=4, n_components=3),
                  SegmentedSTIsomap(n_neighbors=3, n_components=3)):
        model.fit(X, clips)
        assert model.embedding_.shape == (len(X), 3)
        assert 0.0 <= model.residual_variance_ < 0.5
        assert model.n_graph_components_ == len(set(model.graph_component_labels_.tolist()))
        assert model.get_params()["n_components"] == 3
    with pytest.raises(DeriveError, match="components must be one of link, separate"):
        SegmentedSTIsomap(n_neighbors=3, components="joined").fit(X, clips)


def _two_cliques() -> np.ndarray:
    W = np.zeros((8, 8))
    for block in (range(4), range(4, 8)):
        for i in block:
            for j in block:
                W[i, j] = i != j
    W[3, 4] = W[4, 3] = 1.0  # the bridge
    return W


def test_louvain_splits_two_cliques_at_their_bridge_and_modularity_matches_newman():
    W = _two_cliques()
    passes = louvain(W)
    assert [p.tolist() for p in passes] == [[0, 0, 0, 0, 1, 1, 1, 1]]
    # 13 edges, 6 inside each clique; each clique's degree sum is 13 of 26
    assert modularity(W, passes[0]) == pytest.approx(12 / 13 - 0.5)
    assert modularity(W, np.arange(8)) < 0 < modularity(W, passes[0])
    assert modularity(W, np.array([0, 0, 1, 1, 0, 0, 1, 1])) < modularity(W, passes[0])
    assert louvain(np.zeros((3, 3))) == []
    with pytest.raises(DeriveError, match="symmetric"):
        louvain(np.triu(W))


def test_nearest_in_other_groups_skips_own_group_and_stops_at_k():
    neighbors = np.array([[1, 2, 3], [0, 2, 3], [3, 0, 1], [2, 1, 0]])
    labels = np.array([0, 0, 1, 1])
    rows, cols = nearest_in_other_groups(neighbors, labels, 1)
    assert list(zip(rows.tolist(), cols.tolist(), strict=True)) == [(0, 2), (1, 2), (2, 0), (3, 1)]
    rows, cols = nearest_in_other_groups(neighbors, labels, 5)  # fewer than k in the list: all there are
    assert len(rows) == 8 and (labels[rows] != labels[cols]).all()
    with pytest.raises(DeriveError, match="do not exist"):
        nearest_in_other_groups(neighbors + 1, labels, 1)


def _behaviour_stream(rare_link: bool):
    """Three behaviours of two alternating primitives each, four clips per behaviour; the
    primitives' segments are points around their own centres, a behaviour's two centres
    close together."""
    rng = np.random.default_rng(3)
    labels, clips, points = [], [], []
    for b in range(3):
        for c in range(4):
            for k in range(6):
                p = 2 * b + k % 2
                labels.append(p)
                clips.append(f"b{b}c{c}")
                points.append([10.0 * b, 2.0 * (k % 2)] + rng.normal(0, 0.2, 2))
    if rare_link:  # one clip where behaviour 0 runs once into behaviour 1
        for p in (0, 1, 2, 3):
            labels.append(p)
            clips.append("rare")
            points.append([10.0 * (p // 2), 2.0 * (p % 2)] + rng.normal(0, 0.2, 2))
    return np.array(labels), np.array(clips), np.array(points)


@pytest.mark.parametrize("rare_link", [False, True])
def test_transition_communities_group_primitives_that_meet_often(rare_link):
    labels, clips, points = _behaviour_stream(rare_link)
    neighbors, _ = knn(points, 20)
    model = TransitionCommunities().fit(labels, clips, neighbors)
    truth = labels // 2
    assert model.levels_[0].n_groups == 3 and adjusted_rand_index(model.levels_[0].labels, truth) == 1.0
    assert model.converged_ and model.levels_[-1].converged and model.levels_[0].modularity > 0.5
    assert model.graph_.shape == (6, 6) and abs(model.graph_ - model.graph_.T).sum() == 0
    # labels numbered by first appearance, as the primitives are
    assert model.levels_[0].labels[0] == 0 and set(model.levels_[0].labels.tolist()) == {0, 1, 2}
    seed = MetaLevels(n_levels=1, c_sap="auto").fit(points, labels, clips).levels_[0].labels
    if rare_link:
        # the seed's shortest paths join two primitives after a single transition: at every
        # scale its meta level merges behaviours 0 and 1 (ARI 0.55), where the communities
        # weigh one transition against 24 within each behaviour
        for c_sap in (0.01, 0.1, "auto"):
            seed = MetaLevels(n_levels=1, c_sap=c_sap).fit(points, labels, clips).levels_[0].labels
            assert seed[labels == 0][0] == seed[labels == 2][0]
    else:
        assert adjusted_rand_index(seed, truth) == 1.0


def test_transition_communities_validate_their_input():
    labels, clips, points = _behaviour_stream(False)
    neighbors, _ = knn(points, 5)
    with pytest.raises(DeriveError, match="one entry per segment"):
        TransitionCommunities().fit(labels, clips[:-1], neighbors)
    with pytest.raises(DeriveError, match="neighbors must be"):
        TransitionCommunities().fit(labels, clips, neighbors[:-1])
    with pytest.raises(DeriveError, match="resolution > 0"):
        TransitionCommunities(resolution=0).fit(labels, clips, neighbors)


def test_keeping_more_neighbours_changes_nothing_but_returns_them():
    X, clips, _ = abc_segments(1, n_cycles=6)
    plain = SegmentedSTIsomap(n_neighbors=5).fit(X, clips)
    kept = SegmentedSTIsomap(n_neighbors=5, keep_neighbors=12).fit(X, clips)
    assert np.array_equal(plain.embedding_, kept.embedding_) and plain.kept_neighbors_ is None
    assert np.array_equal(kept.kept_neighbors_, knn(X, 12)[0]) and np.array_equal(kept.neighbors_, plain.neighbors_)
    assert SpatialIsomap(keep_neighbors=len(X) + 5).fit(X).kept_neighbors_.shape == (len(X), len(X) - 1)
