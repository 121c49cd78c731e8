"""Derive II: eager evaluation, flowfields, meta-level behaviours, the vocabulary tables."""

from __future__ import annotations

import numpy as np
import pytest
from test_derive import abc_segments

from pdbv.derive.errors import DeriveError
from pdbv.derive.grouping import MetaLevels, adjusted_rand_index, sap_epsilon, sweep_and_prune
from pdbv.derive.isomap import SegmentedSTIsomap
from pdbv.derive.vocabulary import (
    EagerEvaluation,
    Flowfield,
    VocabularyParams,
    derive_vocabulary,
    out_of_sample,
    rbf_interpolate,
    shepard_interpolate,
    unit_ball,
)

LENGTH = 20


@pytest.fixture(scope="module")
def abc_vocab():
    X, clips, truth = abc_segments(2, n_cycles=60, amplitude=(0.3, 2.0), jitter=0.02)
    Y = SegmentedSTIsomap(n_neighbors=6, c_ctn=100).fit_transform(X, clips)
    labels = sweep_and_prune(Y, sap_epsilon(Y, 0.1))
    meta = MetaLevels(n_levels=2).fit(Y, labels, clips)
    starts = np.arange(len(X)) * LENGTH
    vocab = derive_vocabulary(X, Y, clips, starts, starts + LENGTH, [labels, *[lv.labels for lv in meta.levels_]],
                              LENGTH, VocabularyParams(n_samples=20))
    return X, Y, clips, truth, labels, vocab


def test_synthetic_stream_gives_the_right_primitives_and_transitions(abc_vocab):
    X, Y, clips, truth, labels, vocab = abc_vocab
    assert adjusted_rand_index(labels, truth) == 1.0
    prims = vocab.primitives.to_pylist()
    assert len(prims) == 3 and sorted(p["exemplars"] for p in prims) == [60, 60, 60]
    # A -> B -> C -> A: each primitive is followed by exactly one other, always.
    t = [r for r in vocab.transitions.to_pylist() if r["level"] == 1]
    follow = {(r["from_primitive"], r["to_primitive"]): r["probability"] for r in t}
    a, b, c = (labels[truth == k][0] for k in range(3))
    assert follow == {(a, b): 1.0, (b, c): 1.0, (c, a): 1.0}
    assert np.isclose(sum(p["initial_probability"] for p in prims), 1.0)
    ex = vocab.exemplars.to_pylist()
    assert len(ex) == len(X) and {e["primitive"] for e in ex} == {0, 1, 2}


def test_flowfield_from_an_exemplar_start_follows_that_exemplar(abc_vocab):
    X, _, _, _, labels, vocab = abc_vocab
    devs, ends = [], []
    for p, model in vocab.models.items():
        members = np.flatnonzero(labels == p)
        scale = np.abs(X[members]).max()  # the primitive's extent in joint-angle space
        for m in members[:10]:
            ex = X[m].reshape(LENGTH, -1)
            path, dead = model.rollout(ex[0], 200)
            assert not dead
            devs.append(np.min(np.linalg.norm(path[:, None] - ex[None], axis=2), axis=1).max() / scale)
            ends.append(np.linalg.norm(path[-1] - ex[-1]) / scale)
    # Measured with k = 8: median 0.27, worst 0.65 of the primitive's extent along the way;
    # the end posture: median 2%, worst 26%.
    assert np.median(devs) < 0.35 and max(devs) < 0.8, devs
    assert np.median(ends) < 0.05 and max(ends) < 0.35, ends


def test_dead_end_outside_the_support_volume(abc_vocab):
    X, _, _, _, labels, vocab = abc_vocab
    model = vocab.models[0]
    start = X[np.flatnonzero(labels == 0)[0]].reshape(LENGTH, -1)[0]
    far = start + 10.0
    assert not model.in_support(far)
    p = model.predict(far)
    assert p.dead_end and p.posture is None and p.distance > model.support_radius_
    assert model.progress(far) is None
    assert model.progress(start) == pytest.approx(0.0, abs=0.1)
    path, dead = model.rollout(far, 10)
    assert dead and len(path) == 1


def test_pre_and_post_conditions(abc_vocab):
    _, _, _, _, _, vocab = abc_vocab
    model = vocab.models[1]
    (c0, r0), (c1, r1) = model.precondition_, model.postcondition_
    starts, ends = model.trajectories_[:, 0], model.trajectories_[:, -1]
    assert np.mean(np.linalg.norm(starts - c0, axis=1) <= r0) >= 0.85
    assert np.mean(np.linalg.norm(ends - c1, axis=1) <= r1) >= 0.85


def test_shepard_reproduces_exemplars_and_interpolates_between():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(6, 3))
    vals = rng.normal(size=(6, 4))
    np.testing.assert_allclose(shepard_interpolate(pts, pts, vals), vals)
    mid = shepard_interpolate(pts.mean(axis=0, keepdims=True), pts, vals)
    assert np.all(mid >= vals.min(axis=0) - 1e-12) and np.all(mid <= vals.max(axis=0) + 1e-12)
    rb = rbf_interpolate(pts, pts, vals)
    np.testing.assert_allclose(rb, vals, atol=1e-6)


def test_unit_ball_is_uniform_inside():
    pts = unit_ball(20000, 3, np.random.default_rng(1))
    r = np.linalg.norm(pts, axis=1)
    assert r.max() <= 1.0 and abs(np.mean(r < 0.5) - 0.125) < 0.01  # volume fraction of the inner ball


def test_degenerate_groups_do_not_crash():
    rng = np.random.default_rng(2)
    seg = rng.normal(size=(1, LENGTH * 3))
    one = EagerEvaluation(n_samples=5).evaluate(rng.normal(size=(1, 4)), seg, LENGTH)
    assert one.axes.shape[0] == 0 and np.allclose(one.trajectories, seg.reshape(1, LENGTH, 3))
    flat = EagerEvaluation(n_samples=5).evaluate(np.zeros((4, 4)), np.repeat(seg, 4, axis=0), LENGTH)
    assert flat.axes.shape[0] == 0 and np.isfinite(flat.trajectories).all()
    line = np.zeros((5, 4))
    line[:, 0] = np.arange(5)
    on_line = EagerEvaluation(n_samples=50).evaluate(line, rng.normal(size=(5, LENGTH * 3)), LENGTH)
    assert on_line.axes.shape[0] == 1 and np.allclose(on_line.samples[:, 1:], 0)
    with pytest.raises(DeriveError, match="no exemplars"):
        EagerEvaluation().evaluate(np.zeros((0, 4)), np.zeros((0, LENGTH * 3)), LENGTH)
    ff = Flowfield().fit(one.trajectories)
    assert ff.predict(seg.reshape(LENGTH, 3)[0]).posture is not None



def test_keeping_only_the_largest_primitives_models_leaves_the_tables_whole(abc_vocab):
    X, Y, clips, _, labels, vocab = abc_vocab
    # Uneven primitives: the first of the three loses most of its exemplars to singletons.
    uneven = labels.copy()
    lone = np.flatnonzero(labels == 0)[:40]
    uneven[lone] = 3 + np.arange(len(lone))
    starts = np.arange(len(X)) * LENGTH
    args = (X, Y, clips, starts, starts + LENGTH, [uneven], LENGTH, VocabularyParams(n_samples=20))
    every, two = derive_vocabulary(*args), derive_vocabulary(*args, keep_models=2)
    assert len(every.models) == len(every.samples) == uneven.max() + 1
    assert sorted(two.models) == sorted(two.samples) == [1, 2]  # 60 exemplars each; primitive 0 kept 20
    for name in ("primitives", "exemplars", "transitions", "flowfields"):
        assert getattr(two, name).equals(getattr(every, name))
    assert derive_vocabulary(*args, keep_models=0).models == {}

def test_out_of_sample_places_training_segments_at_their_coordinates(abc_vocab):
    X, Y, *_ = abc_vocab
    np.testing.assert_allclose(out_of_sample(X[:5], X, Y), Y[:5])
    new = X[:3] + 1e-3
    assert np.linalg.norm(out_of_sample(new, X, Y) - Y[:3], axis=1).max() < 0.1 * np.ptp(Y[:, 0])


def test_meta_behaviours_have_renormalized_probabilities(abc_vocab):
    *_, vocab = abc_vocab
    meta = vocab.meta_levels.to_pylist()
    for level in {m["level"] for m in meta}:
        for b in {m["behavior"] for m in meta if m["level"] == level}:
            total = sum(m["initial_probability"] for m in meta if m["level"] == level and m["behavior"] == b)
            assert total == pytest.approx(1.0)
    for r in vocab.transitions.to_pylist():
        assert 0 < r["probability"] <= 1
