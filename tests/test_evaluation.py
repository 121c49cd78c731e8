"""Vocabulary quality: the scores, the baselines, the label-free scale, and `pdbv evaluate`."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import SHARED_DATA, needs_shared_data, run_pdbv

from pdbv.derive.evaluation import (
    EvaluationParams,
    chance_purity,
    combine_votes,
    confusion_counts,
    decode_by_distances,
    decode_by_primitives,
    decoding_distances,
    describe_choices,
    evaluate_classification,
    evaluate_vocabulary,
    group_scores,
    groups_at_count,
    knn_label_agreement,
    leave_one_group_out,
    nearest_columns,
    nearest_neighbor_pca,
    pair_shares,
    samme_weight,
)
from pdbv.derive.grouping import (
    PrimitiveGrouping,
    choose_sap_scale,
    complete_linkage,
    neighbourhood_diameter,
    resolve_c_sap,
    sap_epsilon,
    sweep_and_prune,
)
from pdbv.derive.timenorm import balance_posture, motion_shape


def test_pair_shares_count_same_group_pairs_across_takes_and_styles():
    # group 0 holds segments 0, 1, 2; group 1 holds 3, 4. Pairs: (0,1) a/a s/s, (0,2) a/b s/t,
    # (1,2) a/b s/t, (3,4) b/b t/s.
    shares = pair_shares(np.array([0, 0, 0, 1, 1]), np.array(list("aabbb")), np.arange(5),
                         np.array(["s", "s", "t", "t", "s"]))
    assert shares["pairs"] == 4
    assert shares["label_precision"] == pytest.approx(2 / 4)
    assert shares["cross_take_share"] == 1.0 and shares["cross_take_precision"] == pytest.approx(2 / 4)
    assert shares["cross_style_share"] == pytest.approx(3 / 4)
    assert shares["cross_style_precision"] == pytest.approx(1 / 3)
    # every pair within one take: nothing crosses
    within = pair_shares(np.array([0, 0, 1, 1]), np.array(list("aabb")), np.array([0, 0, 1, 1]))
    assert within["cross_take_share"] == 0.0 and within["cross_take_precision"] is None
    assert within["cross_style_share"] is None


def test_chance_purity_is_what_a_shuffled_grouping_of_the_same_sizes_scores():
    labels = np.repeat(list("abcd"), 25)
    perfect = np.repeat(np.arange(4), 25)
    assert group_scores(perfect, labels, np.arange(100))["purity"] == 1.0
    chance = chance_purity(perfect, labels, shuffles=50)
    assert 0.25 <= chance < 0.45  # four equal groups of four equal labels, shuffled
    singletons = np.arange(100)
    assert chance_purity(singletons, labels) == 1.0  # purity of singletons is trivially 1


def test_groups_at_count_finds_the_separation_that_gives_the_count():
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0], [10, 0], [0, 10], [10, 10], [5, 20]], dtype=float)
    Y = np.vstack([c + rng.normal(scale=0.3, size=(30, 2)) for c in centres])
    for n in (1, 5):
        assert groups_at_count(Y, n).max() + 1 == n
    assert groups_at_count(Y, 7).max() + 1 == 7  # between 5 and 8 groups the bisection still lands on 7


def test_groups_at_count_cuts_complete_linkage_at_the_count_too():
    rng = np.random.default_rng(0)
    Y = np.vstack([c + rng.normal(scale=0.3, size=(20, 2)) for c in ([0, 0], [10, 0], [0, 10])])
    assert groups_at_count(Y, 3, method="complete-linkage").max() + 1 == 3
    with pytest.raises(Exception, match="unknown grouping method"):
        groups_at_count(Y, 3, method="k-means")


def test_complete_linkage_does_not_chain_where_sweep_and_prune_does():
    # A line of points 1 apart: every gap is under sweep-and-prune's 1.5, so it is one group;
    # complete linkage at a diameter of 2.5 keeps groups of at most three neighbours.
    Y = np.column_stack([np.arange(30.0), np.zeros(30)])
    assert sweep_and_prune(Y, 1.5).max() == 0
    labels = complete_linkage(Y, 2.5, attach_singletons=False)
    for g in np.unique(labels):
        members = Y[labels == g, 0]
        assert members.max() - members.min() <= 2.5
    assert labels.max() + 1 >= 10
    assert list(labels) == sorted(labels)  # numbered by first appearance, in order along the line


def test_complete_linkage_attaches_a_lone_point_to_its_nearest_group():
    # A tight pair at 0 and 0.2 and a point at 1.1: complete linkage at 1.0 cannot take it
    # into the pair (1.1 from its far end), though it lies 0.9 from the near one.
    Y = np.array([[0.0], [0.2], [1.1], [9.0]])
    assert list(complete_linkage(Y, 1.0, attach_singletons=False)) == [0, 0, 1, 2]
    assert list(complete_linkage(Y, 1.0)) == [0, 0, 0, 1]  # the far point stays alone


def test_primitive_grouping_reads_its_diameter_from_the_neighbourhoods():
    Y = np.column_stack([np.arange(10.0), np.zeros(10)])
    assert neighbourhood_diameter(Y, 1) == pytest.approx(1.0)
    assert neighbourhood_diameter(Y, 2) == pytest.approx((2 * 2 + 8 * 1) / 10)  # the ends reach 2 away
    grouping = PrimitiveGrouping(diameter_neighbors=1, attach_singletons=False).fit(Y)
    assert grouping.scale_ == pytest.approx(1.0) and grouping.diameter_ == pytest.approx(1.0 / 9)
    assert np.bincount(grouping.labels_).max() == 2  # pairs of neighbours, nothing wider
    fixed = PrimitiveGrouping(max_diameter=1.0).fit(Y)  # the whole diagonal
    assert fixed.labels_.max() == 0
    seed = PrimitiveGrouping(method="sweep-and-prune", c_sap=0.01).fit(Y)
    assert seed.c_sap_ == 0.01 and seed.labels_.max() == 9
    assert PrimitiveGrouping().fit(np.zeros((5, 3))).labels_.max() == 0  # motionless: one group
    with pytest.raises(Exception, match="sweep-and-prune scale"):
        PrimitiveGrouping(c_sap=0.05).fit(Y)  # would be ignored by complete linkage
    with pytest.raises(Exception, match="complete linkage's"):
        PrimitiveGrouping(method="sweep-and-prune", max_diameter=0.1).fit(Y)
    with pytest.raises(Exception, match="unknown grouping method"):
        PrimitiveGrouping(method="k-means").fit(Y)


def test_conflicting_grouping_settings_fail_when_the_workflow_loads():
    from pdbv.workflows import load_workflow
    from pdbv.workflows.errors import WorkflowError

    with pytest.raises(WorkflowError, match=r"pdbv\.yaml:\d+: stage 'groups': c_sap / eps \(0\.05"):
        load_workflow("pdbv", ["groups.c_sap=0.05"])
    with pytest.raises(WorkflowError, match="max_diameter must be positive"):
        load_workflow("pdbv", ["groups.max_diameter=-1"])
    load_workflow("pdbv", ["groups.method=sweep-and-prune", "groups.c_sap=0.05"])
    load_workflow("pdbv", preset="seed")


def test_complete_linkage_refuses_more_segments_than_its_memory_allows(monkeypatch):
    import pdbv.derive.grouping as grouping

    monkeypatch.setattr(grouping, "COMPLETE_LINKAGE_MAX_POINTS", 50)
    Y = np.random.default_rng(0).normal(size=(60, 3))
    with pytest.raises(Exception, match="60 segments.*sweep-and-prune"):
        PrimitiveGrouping().fit(Y)
    with pytest.raises(Exception, match="60 segments"):
        groups_at_count(Y, 5, method="complete-linkage")  # the evaluation's baselines too
    assert PrimitiveGrouping(method="sweep-and-prune").fit(Y).labels_.shape == (60,)


def test_choose_sap_scale_reads_the_number_of_blobs_from_the_data():
    rng = np.random.default_rng(1)
    centres = rng.uniform(-20, 20, size=(4, 3))
    Y = np.vstack([c + rng.normal(scale=0.4, size=(40, 3)) for c in centres])
    labels = sweep_and_prune(Y, sap_epsilon(Y, choose_sap_scale(Y)))
    assert labels.max() + 1 == 4
    assert resolve_c_sap(Y, 0.02) == 0.02
    with pytest.raises(Exception, match="auto"):
        resolve_c_sap(Y, "bogus")
    assert choose_sap_scale(Y[:3]) == 0.01  # too few points for any grouping: the seed's value


def test_choose_sap_scale_passes_over_a_lump_against_a_few_outliers():
    # Three separate blobs of 60 points and, far off, two outliers: at a coarse scale the
    # blobs chain into one lump of 180 that scores the best silhouette against the outliers.
    rng = np.random.default_rng(3)
    blobs = np.vstack([c + rng.normal(scale=0.3, size=(60, 2)) for c in ([0, 0], [4, 0], [8, 0])])
    Y = np.vstack([blobs, [[200.0, 200.0], [-200.0, 210.0]]])
    from sklearn.metrics import silhouette_score

    lump = sweep_and_prune(Y, 5.0)
    assert np.bincount(lump).max() == 180 and silhouette_score(Y, lump) > 0.9
    labels = sweep_and_prune(Y, sap_epsilon(Y, choose_sap_scale(Y)))
    assert np.bincount(labels).max() <= len(Y) / 2
    assert len({labels[0], labels[60], labels[120]}) == 3


def test_decoding_votes_with_the_labels_of_the_primitives_segments_decode_to():
    train = np.array([[0.0, 0.0], [0.1, 0.0], [5.0, 5.0], [5.1, 5.0]])
    prims = np.array([0, 0, 1, 1])
    label, votes = decode_by_primitives(train, prims, ["wave", "wave", "bow", "bow"],
                                        np.array([[5.05, 4.9], [0.05, 0.1]]), [30, 10], neighbors=1)
    assert label == "bow" and votes == {"bow": 30.0, "wave": 10.0}
    # three neighbours: the r-th nearest training segment's primitive votes with weight 1/r
    label, votes = decode_by_primitives(train, prims, ["wave", "wave", "bow", "bow"],
                                        np.array([[5.05, 4.9], [0.05, 0.1]]), [30, 10], neighbors=3)
    assert label == "bow"
    assert votes["bow"] == pytest.approx(30 * 1.5 + 10 / 3) and votes["wave"] == pytest.approx(30 / 3 + 10 * 1.5)
    with pytest.raises(Exception, match="neighbors"):
        decode_by_primitives(train, prims, ["wave"] * 4, train, [1] * 4, neighbors=0)


def test_exemplars_vote_their_own_labels_where_a_primitive_mixes_them():
    # One primitive holds both labels; only the exemplars' own labels tell the take apart.
    distances = np.array([[0.1, 3.0, 2.0, 4.0]])
    labels = ["wave", "bow", "wave", "bow"]
    mixed = np.zeros(4, dtype=int)
    assert decode_by_distances(distances, mixed, labels, [10], neighbors=1)[1] == {"wave": 5.0, "bow": 5.0}
    assert decode_by_distances(distances, mixed, labels, [10], neighbors=1, votes="exemplars") == \
        ("wave", {"wave": 10.0})
    with pytest.raises(Exception, match="votes 'ballot'"):
        decode_by_distances(distances, mixed, labels, [10], votes="ballot")



def test_decoding_from_distances_is_decoding_from_segments():
    rng = np.random.default_rng(5)
    train, test = rng.normal(size=(12, 4)), rng.normal(size=(3, 4))
    prims, labels = rng.integers(0, 4, 12), rng.choice(["a", "b", "c"], 12)
    distances = np.linalg.norm(test[:, None] - train[None], axis=-1)
    assert decode_by_distances(distances, prims, labels, [5, 9, 2]) == \
        decode_by_primitives(train, prims, labels, test, [5, 9, 2])
    together = decoding_distances(train, "positions", {"angles": 3 * train})
    assert set(together) == {"positions", "angles", "positions+angles"}
    # each kind divided by its RMS: three times the same features weigh as much as they do
    assert np.allclose(together["positions+angles"] * np.sqrt(np.mean(train ** 2)),
                       np.sqrt(2) * together["positions"], atol=1e-4)


def _noise_and_signal_kinds():
    """Two labels, four styles, three takes each of two segments: the vocabulary's own
    features (noise) and another kind that tells the labels apart."""
    rng = np.random.default_rng(6)
    take_labels = np.array(["wave", "bow", "wave"] * 4)
    take_groups = np.repeat(["s1", "s2", "s3", "s4"], 3)
    segment_takes = np.repeat(np.arange(12), 2)
    own = rng.normal(size=(24, 5))
    other = np.where(take_labels[segment_takes][:, None] == "wave", 0.0, 4.0) + rng.normal(scale=0.3, size=(24, 5))
    return take_labels, take_groups, segment_takes, own, other


def test_classification_decodes_by_the_features_the_training_styles_say_read_the_labels():
    # The vocabulary's own features are noise; the other kind tells the labels apart.
    take_labels, take_groups, segment_takes, own, other = _noise_and_signal_kinds()

    def each_its_own(X, clips):
        return np.arange(len(X))

    def scores(decoding):
        return evaluate_vocabulary(own, segment_takes, np.full(24, 30), own[:, :3], [np.arange(24)],
                                   [f"t{k}" for k in range(12)], take_labels, take_groups, own[::2],
                                   each_its_own, EvaluationParams(decoding=decoding, votes="select", threads=1,
                                                                  balance_posture="", shape_views=""),
                                   other_segments={"angles": other}, segment_features="positions")

    chosen = scores("select")
    c = chosen.summary["classification"]
    assert c["decoding"] == {"angles": 4} and [f["decoding"] for f in chosen.folds] == ["angles"] * 4
    assert c["vocabulary"] == c["vocabulary_angles"] == 1.0
    assert c["vocabulary_positions"] < 0.9  # what the vocabulary's own features would have scored
    fixed = scores("positions").summary["classification"]
    assert fixed["decoding"] == {"positions": 4} and fixed["vocabulary"] == c["vocabulary_positions"]
    assert c["votes"] == {"primitives": 4}  # a primitive of one votes as its exemplar does: ties go to primitives
    with pytest.raises(Exception, match="decoding 'velocity'"):
        scores("velocity")


def test_nearest_columns_are_a_stable_argsorts_first_k_ties_included():
    rng = np.random.default_rng(3)
    d = rng.integers(0, 4, size=(50, 30)).astype(np.float32)  # many ties, at the boundary too
    for k in (1, 3, 7, 30, 40):
        assert np.array_equal(nearest_columns(d, k), np.argsort(d, axis=1, kind="stable")[:, :k])


def test_samme_weight_gives_chance_no_say_and_more_to_the_better_record():
    assert samme_weight(5, 10, 2) == pytest.approx(0.0)  # a coin among two labels
    assert samme_weight(25, 100, 4) == pytest.approx(0.0, abs=0.02)  # chance among four
    assert samme_weight(0, 10, 2) == 0.0  # worse than chance: no say, not a negative one
    assert 0 < samme_weight(7, 10, 2) < samme_weight(9, 10, 2) < samme_weight(10, 10, 2) < np.inf
    assert samme_weight(7, 10, 4) > samme_weight(7, 10, 2)  # 70% means more among more labels


def test_combine_votes_adds_each_decodings_shares_with_its_weight():
    long_take = {"wave": 300.0, "bow": 200.0}  # a decoding's votes scale with the take's frames
    short = {"bow": 2.0, "wave": 1.0}
    # as shares, 0.6 wave / 0.4 bow against 1/3 wave / 2/3 bow: bow with equal weights
    assert combine_votes([long_take, short], [1.0, 1.0]) == "bow"
    assert combine_votes([long_take, short], [3.0, 1.0]) == "wave"
    assert combine_votes([long_take, short], [1.0, 0.0]) == "wave"
    assert combine_votes([{"a": 1.0, "b": 1.0}], [1.0]) == "a"  # ties to the first label, as decoding breaks them


def test_classification_ensemble_weighs_each_kind_by_the_held_out_training_styles():
    # The vocabulary's own features are noise; the other kind tells the labels apart. The
    # ensemble gives the noise (about chance on the held-out training styles) less say.
    take_labels, take_groups, segment_takes, own, other = _noise_and_signal_kinds()
    result = evaluate_vocabulary(own, segment_takes, np.full(24, 30), own[:, :3], [np.arange(24)],
                                 [f"t{k}" for k in range(12)], take_labels, take_groups, own[::2],
                                 lambda X, clips: np.arange(len(X)),
                                 EvaluationParams(threads=1, balance_posture="", shape_views=""),
                                 other_segments={"angles": other}, segment_features="positions")
    c = result.summary["classification"]
    assert c["decoding"] == {"ensemble": 4} and c["chosen"] == {"ensemble_exemplars": 4}
    assert c["weights"]["angles"] > 2 * c["weights"]["positions"]
    assert all(f["weight_angles"] > f["weight_positions"] for f in result.folds)
    assert c["vocabulary"] == c["vocabulary_ensemble_exemplars"] == c["vocabulary_angles"] == 1.0
    assert c["vocabulary_positions"] < 0.9
    assert describe_choices(c).startswith("ensemble (exemplars vote) in 4 folds; weights angles 2.")
    # every take read right: all on the diagonal, and the same counts as SQL rows
    assert c["confusion"] == {"labels": ["bow", "wave"], "counts": [[4, 0], [0, 8]]}
    assert sorted((r["method"], r["metric"], r["value"]) for r in result.rows if r["scope"] == "confusion") == \
        [("bow", "bow", 4.0), ("wave", "wave", 8.0)]


def test_confusion_counts_are_true_labels_against_what_they_were_read_as():
    c = confusion_counts([("wave", "wave"), ("wave", "bow"), ("bow", "bow"), ("raise", "wave")])
    assert c["labels"] == ["bow", "raise", "wave"]
    assert c["counts"] == [[1, 0, 0], [0, 0, 1], [1, 0, 1]]
    assert confusion_counts([]) == {"labels": [], "counts": []}


def test_classification_lets_the_exemplars_vote_where_the_training_styles_say_primitives_mix_labels():
    rng = np.random.default_rng(7)
    take_labels = np.array(["wave", "bow", "wave"] * 4)
    take_groups = np.repeat(["s1", "s2", "s3", "s4"], 3)
    segment_takes = np.repeat(np.arange(12), 2)
    X = np.where(take_labels[segment_takes][:, None] == "wave", 0.0, 4.0) + rng.normal(scale=0.3, size=(24, 5))

    def one_lump(X, clips):
        return np.zeros(len(X), dtype=int)

    def scores(votes):
        return evaluate_vocabulary(X, segment_takes, np.full(24, 30), X[:, :3], [np.arange(24)],
                                   [f"t{k}" for k in range(12)], take_labels, take_groups, X[::2], one_lump,
                                   EvaluationParams(votes=votes, threads=1), segment_features="positions")

    chosen = scores("select")
    c = chosen.summary["classification"]
    assert c["votes"] == {"exemplars": 4} and c["chosen"] == {"positions_exemplars": 4}
    assert c["vocabulary"] == c["vocabulary_positions_exemplars"] == 1.0
    assert c["vocabulary_positions"] < 0.9  # one primitive of both labels votes the training prior
    assert describe_choices(c) == "positions (exemplars vote) in 4 folds"
    assert scores("primitives").summary["classification"]["vocabulary"] == c["vocabulary_positions"]
    with pytest.raises(Exception, match="votes 'ballot'"):
        scores("ballot")

def test_balancing_posture_weighs_a_stoop_no_more_than_the_movement():
    t = np.linspace(0, 2 * np.pi, 20)
    wave = np.stack([np.sin(t), np.zeros_like(t)], axis=1)  # the arm moves, the trunk holds
    bow = np.stack([np.zeros_like(t), np.sin(t)], axis=1)  # the trunk moves
    # three styles, each bending the trunk more than the last, perform both
    X = np.stack([m + np.array([0.0, stoop]) for m in (wave, bow) for stoop in (0.0, 1.5, 3.0)]).reshape(6, -1)
    raw = np.linalg.norm(X[:, None] - X[None], axis=-1) + np.diag([np.inf] * 6)
    assert raw[0].argmin() == 3  # sample by sample, the upright wave is nearest the upright bow
    B = balance_posture(X, 20)
    balanced = np.linalg.norm(B[:, None] - B[None], axis=-1) + np.diag([np.inf] * 6)
    assert balanced[0].argmin() == 1 and balanced[3].argmin() == 4  # each nearest its own movement
    # the two parts spread alike, and a pose common to every segment changes nothing
    Z = B.reshape(6, 20, 2)
    mean = Z.mean(axis=1, keepdims=True)
    assert np.sqrt(np.mean((Z - mean) ** 2)) == pytest.approx(np.sqrt(np.mean((mean - mean.mean(axis=0)) ** 2)))
    # balanced once is balanced: an embedding that balanced its segments and an evaluation
    # that balances them again compare the same rows
    assert np.allclose(balance_posture(B, 20), B)
    shifted = balance_posture(X + np.tile([5.0, -2.0], 20), 20)
    assert np.allclose(np.linalg.norm(shifted[:, None] - shifted[None], axis=-1) + np.diag([np.inf] * 6), balanced)
    with pytest.raises(Exception, match="not rows of 7 samples"):
        balance_posture(X, 7)


def test_motion_shape_keeps_a_movements_course_whatever_its_size_and_posture():
    t = np.linspace(0, 2 * np.pi, 20)
    wave = np.stack([np.sin(t), np.zeros_like(t)], axis=1)
    circle = np.stack([np.sin(t), np.cos(t)], axis=1)
    still = np.tile([0.4, -1.0], (20, 1))
    # a wide, raised wave; the same wave small and low; a circle; a pose held
    X = np.stack([3.0 * wave + [0.0, 2.0], 0.5 * wave - [1.0, 0.0], circle, still]).reshape(4, -1)
    S = motion_shape(X, 20)
    assert np.allclose(S[0], S[1])  # size and posture gone
    assert np.sqrt(np.mean(S[:3] ** 2, axis=1)) == pytest.approx([1.0, 1.0, 1.0])
    assert np.linalg.norm(S[0] - S[2]) > 0.5  # the course still tells a wave from a circle
    assert np.array_equal(S[3], np.zeros(40))  # nothing moves: no shape, no division by zero
    assert np.allclose(motion_shape(S, 20), S)
    with pytest.raises(Exception, match="not rows of 7 samples"):
        motion_shape(X, 7)


def test_classification_ensemble_pools_a_kinds_views_into_one_member():
    # Two labels differ in the course of the movement; each style performs both larger or
    # smaller and about another posture. The vocabulary's positions are noise.
    rng = np.random.default_rng(8)
    t = np.linspace(0, 2 * np.pi, 10)
    course = {"wave": np.stack([np.sin(t), np.sin(2 * t)], 1), "bow": np.stack([np.cos(t), np.sin(t)], 1)}
    take_labels = np.array(["wave", "bow", "wave"] * 4)
    take_groups = np.repeat(["s1", "s2", "s3", "s4"], 3)
    size, posture = {"s1": 0.5, "s2": 1.0, "s3": 2.0, "s4": 4.0}, {"s1": 0.0, "s2": 3.0, "s3": -2.0, "s4": 5.0}
    segment_takes = np.repeat(np.arange(12), 2)
    angles = np.stack([size[take_groups[k]] * course[take_labels[k]] + posture[take_groups[k]]
                       + rng.normal(scale=0.05, size=(10, 2)) for k in segment_takes]).reshape(24, -1)
    own = rng.normal(size=(24, 20))
    result = evaluate_vocabulary(own, segment_takes, np.full(24, 30), own[:, :3], [np.arange(24)],
                                 [f"t{k}" for k in range(12)], take_labels, take_groups, own[::2],
                                 lambda X, clips: np.arange(len(X)), EvaluationParams(threads=1),
                                 other_segments={"angles": angles}, segment_features="positions",
                                 segment_length=10)
    c = result.summary["classification"]
    assert c["vocabulary_angles-shape_exemplars"] == 1.0 and c["vocabulary"] == 1.0
    assert set(c["weights"]) == {"positions", "angles"} and set(c["view_weights"]) == {"angles", "angles-shape"}
    assert all(f["view_weight_angles-shape"] > 0 and f["view_weight_angles"] > 0 for f in result.folds)
    assert c["weights"]["angles"] > c["weights"]["positions"]
    assert "(views angles " in describe_choices(c)
    fixed = evaluate_vocabulary(own, segment_takes, np.full(24, 30), own[:, :3], [np.arange(24)],
                                [f"t{k}" for k in range(12)], take_labels, take_groups, own[::2],
                                lambda X, clips: np.arange(len(X)), EvaluationParams(threads=1, decoding="angles-shape"),
                                other_segments={"angles": angles}, segment_features="positions", segment_length=10)
    assert fixed.summary["classification"]["decoding"] == {"angles-shape": 4}
    assert fixed.summary["classification"]["vocabulary"] == 1.0
    # without the shape: the pair of kinds as before, no views
    plain = evaluate_vocabulary(own, segment_takes, np.full(24, 30), own[:, :3], [np.arange(24)],
                                [f"t{k}" for k in range(12)], take_labels, take_groups, own[::2],
                                lambda X, clips: np.arange(len(X)), EvaluationParams(threads=1, shape_views=""),
                                other_segments={"angles": angles}, segment_features="positions",
                                segment_length=10).summary["classification"]
    assert "vocabulary_angles-shape_exemplars" not in plain and plain["view_weights"] == {}
    assert set(plain["weights"]) == {"positions", "angles"} and "(views" not in describe_choices(plain)


def test_knn_label_agreement_separates_a_good_embedding_from_a_mixed_one():
    rng = np.random.default_rng(2)
    takes = np.repeat(np.arange(8), 20)
    labels = np.where(takes % 2 == 0, "walk", "run")
    good = np.where(labels[:, None] == "walk", 0.0, 10.0) + rng.normal(size=(160, 3))
    mixed = rng.normal(size=(160, 3))
    assert knn_label_agreement(good, labels, takes, 5) == 1.0
    assert 0.3 < knn_label_agreement(mixed, labels, takes, 5) < 0.7


def test_knn_label_agreement_counts_only_neighbours_from_other_takes_in_every_block():
    # On a line: each point's own take lies nearest, so only the skip makes the answer.
    Y = np.array([[0.0], [0.1], [1.0], [1.1], [3.0], [3.1]])
    takes = np.array([0, 0, 1, 1, 2, 2])
    labels = np.array(["a", "a", "a", "a", "b", "b"])
    # nearest of another take: 0,1 -> take 1 (a); 2,3 -> take 0 (a); 4,5 -> take 1 (a)
    assert knn_label_agreement(Y, labels, takes, 1) == pytest.approx(4 / 6)
    assert knn_label_agreement(Y, labels, takes, 1, block=1) == pytest.approx(4 / 6)
    rng = np.random.default_rng(4)
    Z, t, lab = rng.normal(size=(300, 40)), rng.integers(0, 7, 300), rng.integers(0, 3, 300)
    assert knn_label_agreement(Z, lab, t, 10, block=64) == pytest.approx(knn_label_agreement(Z, lab, t, 10))
    # fewer points outside a take than k: the share is over those there are
    assert knn_label_agreement(Y[:4], labels[:4], takes[:4], 5) == 1.0


def test_leave_one_group_out_classification_of_separable_takes():
    rng = np.random.default_rng(3)
    labels = np.array(["a", "b", "c"] * 4)
    groups = np.repeat(["s1", "s2", "s3", "s4"], 3)
    rows = np.array([{"a": 0.0, "b": 5.0, "c": 10.0}[lab] for lab in labels])[:, None] + rng.normal(
        scale=0.2, size=(12, 6))
    folds = leave_one_group_out(groups)
    assert [f[0] for f in folds] == ["s1", "s2", "s3", "s4"] and all(f[2].sum() == 3 for f in folds)
    assert nearest_neighbor_pca(rows[:9], labels[:9], rows[9:], 3) == labels[9:].tolist()
    calls = []

    def vocabulary(train, test):
        calls.append((train.copy(), test.copy()))
        return ["a"] * int(test.sum())

    result = evaluate_classification(rows, labels, groups, vocabulary, n_components=3)
    assert result["nn_pca"] == 1.0 and result["vocabulary"] == pytest.approx(1 / 3)
    assert result["majority"] == pytest.approx(1 / 3)
    assert all(not (tr & te).any() for tr, te in calls)  # a fold never trains on what it tests


@needs_shared_data
def test_pdbv_evaluate_scores_real_takes_in_unseen_styles(tmp_path):
    """Two gestures in three styles of the real Bandai takes: the pdbv workflow runs its
    evaluation, `pdbv evaluate` scores again and stores the same, queryable tables."""
    import csv

    with open(SHARED_DATA / "MANIFEST.tsv") as f:
        rows = [r for r in csv.DictReader(f, delimiter="\t")
                if r["label"] in ("bow", "byebye") and r["style"] in ("normal", "happy", "old")]
    folder = tmp_path / "takes"
    folder.mkdir()
    for r in rows:
        shutil.copy(SHARED_DATA / r["path"], folder)
    with open(folder / "MANIFEST.tsv", "w") as f:
        f.write("file\tlabel\tstyle\n" + "".join(f"{r['path'].rsplit('/', 1)[1]}\t{r['label']}\t{r['style']}\n"
                                                 for r in rows))
    catalog = tmp_path / "cat"
    run_pdbv("ingest", folder, "-d", "g", "--workers", "2", catalog=catalog)
    run_pdbv("run", "pdbv", "-d", "g", "--workers", "2", catalog=catalog)
    summary = json.loads(run_pdbv("evaluate", "g", "--json", "--workers", "2", catalog=catalog))
    assert summary["takes"] == len(rows) == 6 and summary["labelled_takes"] == 6
    c = summary["classification"]
    assert c["group_column"] == "style" and c["majority"] == pytest.approx(0.5)
    assert 0.0 <= c["vocabulary"] <= 1.0 and 0.0 <= c["nn_pca"] <= 1.0
    assert 0.0 <= c["nn_pca_angles"] <= 1.0  # the 1-NN on the features the segments were not compared by
    # each fold's positions and angles voted together, weighted by the training styles; every
    # way of decoding is scored beside
    assert c["decoding"] == {"ensemble": 3} and set(c["weights"]) == {"positions", "angles"}
    assert all(w >= 0 for w in c["weights"].values())
    assert c["vocabulary"] == pytest.approx(c["vocabulary_ensemble_exemplars"])
    assert all(0.0 <= c[f"vocabulary_{k}"] <= 1.0 for k in ("positions", "angles", "positions+angles"))
    p = summary["primitives"]
    assert p["count"] >= 2 and p["chance_purity"] <= p["purity"] <= 1.0
    assert set(p["baselines"]) == {"pca", "isomap"}
    folds = json.loads(run_pdbv("catalog", "query", "SELECT held_out, takes FROM evaluation_folds ORDER BY 1",
                                "--json", catalog=catalog))
    assert folds == [{"held_out": s, "takes": 2} for s in ("happy", "normal", "old")]
    scored = json.loads(run_pdbv("catalog", "query", "SELECT value FROM evaluation WHERE scope = 'classification' "
                                 "AND method = 'nn_pca'", "--json", catalog=catalog))
    assert [r["value"] for r in scored] == [pytest.approx(c["nn_pca"])] * len(scored)
    text = run_pdbv("evaluate", "g", "--group-column", "label", catalog=catalog)
    # Holding out each label leaves a label the training takes never had: nothing classifies it.
    assert "classification of takes in unseen label values: vocabulary 0.000" in text
    assert "1-NN on PCA of angles" in text
    assert sum(c["votes"].values()) == 3 and set(c["votes"]) <= {"primitives", "exemplars"}
    fixed = json.loads(run_pdbv("evaluate", "g", "--decoding", "angles", "--votes", "primitives", "--json",
                                catalog=catalog))
    assert fixed["classification"]["decoding"] == {"angles": 3} and fixed["classification"]["votes"] == {"primitives": 3}
    assert fixed["classification"]["vocabulary"] == pytest.approx(c["vocabulary_angles"])
    _check_report_page(catalog, tmp_path, primitives=p["count"])


def _check_report_page(catalog, tmp_path, primitives: int) -> None:
    """`pdbv report` of that vocabulary, opened in headless Chromium: every primitive's
    skeleton plays, the evaluation is on the page, and the console stays clean."""
    import cv2
    from conftest import HeadlessChromium

    out = run_pdbv("report", "g", "-o", tmp_path / "page", catalog=catalog)
    page = tmp_path / "page" / "index.html"
    assert f"wrote {page}" in out and (tmp_path / "page" / "evaluation.png").exists()
    text = page.read_text()
    assert text.count('class="card"') == primitives and "<h2>Evaluation</h2>" in text and "meta level 2" in text
    browser = HeadlessChromium()
    try:
        browser.open(page.as_uri())
        # Only the page's own line: no error, warning, uncaught exception or failed load.
        assert [kind for kind, _ in browser.console()] == ["log"], browser.console()
        assert browser.evaluate("document.querySelectorAll('canvas[data-primitive]').length") == primitives
        assert int(browser.evaluate("document.body.dataset.framesDrawn")) >= primitives
        # Each canvas has a skeleton on it (dark pixels), not only its background.
        drawn = browser.evaluate("Array.from(document.querySelectorAll('canvas')).map(c => { const d = "
                                 "c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0; "
                                 "for (let i = 3; i < d.length; i += 4) n += d[i] > 0; return n; })")
        assert len(drawn) == primitives and min(drawn) > 100
        browser.screenshot(tmp_path / "page.png")
    finally:
        browser.close()
    shot = cv2.imread(str(tmp_path / "page.png"))
    assert shot.shape[1] == 1200 and shot.shape[0] > 1500 and (shot < 100).any(axis=2).mean() > 0.01


def test_evaluate_without_labels_scores_only_segments(tmp_path):
    from pdbv.ingest.samples import sample_paths

    catalog = tmp_path / "cat"
    takes = [str(p) for p in sample_paths() if p.name.startswith("131_")]
    run_pdbv("ingest", *takes, "-d", "c", "--no-manifest", "--workers", "2", catalog=catalog)
    run_pdbv("run", "pdbv", "-d", "c", "--workers", "2", catalog=catalog)
    out = run_pdbv("evaluate", "c", "--workers", "2", catalog=catalog, with_stderr=True)
    assert "segments" in out and "fewer than two labels" in out
