"""Synthesis, classification and controller execution with a vocabulary (seed chapter 6)."""

from __future__ import annotations

import numpy as np
import pytest
from test_vocabulary import LENGTH, abc_vocab  # noqa: F401  (the shared synthetic vocabulary)

from pdbv.synthesize.encoding import controller_encoding, execute_controller, trajectory_encoding
from pdbv.synthesize.synthesis import concatenation_synthesis, forward_model_synthesis


def _model_parts(vocab):
    prims = vocab.primitives.to_pylist()
    g = len(prims)
    trans = np.zeros((g, g))
    for r in vocab.transitions.to_pylist():
        if r["level"] == 1:
            trans[r["from_primitive"], r["to_primitive"]] = r["probability"]
    initial = {p["primitive"]: p["initial_probability"] for p in prims}
    return vocab.models, initial, trans


def test_concatenation_synthesis_reproduces_transition_statistics(abc_vocab):  # noqa: F811
    *_, vocab = abc_vocab
    models, initial, trans = _model_parts(vocab)
    trajectories = {p: m.trajectories_ for p, m in models.items()}
    res = concatenation_synthesis(trajectories, initial, trans, 3000, validity=0.3, seed=7)
    assert res.dead_end is None and res.n_frames == 3000
    counts = res.transition_counts(len(trans))
    observed = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1)
    assert np.abs(observed - trans).max() < 0.05  # A -> B -> C -> A with probability 1
    assert set(np.unique(res.primitive)) == set(models)


def test_concatenation_reports_a_dead_end():
    traj = {0: np.zeros((2, 5, 3)), 1: np.ones((2, 5, 3)) * 10}
    res = concatenation_synthesis(traj, {0: 1.0, 1: 0.0}, np.array([[0.0, 1.0], [1.0, 0.0]]), 100, validity=0.5)
    assert res.dead_end is not None and res.dead_end["primitive"] == 0 and res.dead_end["frame"] == 5
    assert res.n_frames == 5


def test_forward_model_synthesis_runs_long_and_follows_transitions(abc_vocab):  # noqa: F811
    *_, vocab = abc_vocab
    models, initial, trans = _model_parts(vocab)
    res = forward_model_synthesis(models, initial, trans, 2000, seed=3)
    assert res.n_frames >= 200
    seq = [p for _, p in res.switches]
    for a, b in zip(seq[:-1], seq[1:], strict=False):
        assert trans[a, b] > 0  # every switch follows a transition of the vocabulary
    if res.dead_end is not None:
        assert {"frame", "primitive", "reason"} <= set(res.dead_end)
    assert np.isfinite(res.postures).all() and res.jerk()["max"] >= 0


def test_exemplars_classify_into_their_own_primitive(abc_vocab):  # noqa: F811
    X, _, _, _, labels, vocab = abc_vocab
    hits = total = 0
    for m in range(0, len(X), 7):
        ex = X[m].reshape(LENGTH, -1)
        enc = trajectory_encoding(ex, vocab.models, interval=5, horizon=5)
        won = [w for w in enc.labels if w >= 0]
        total += 1
        hits += bool(won) and np.bincount(won).argmax() == labels[m]
    assert hits / total >= 0.9, hits / total


def test_executing_an_exemplars_label_string_stays_close(abc_vocab):  # noqa: F811
    X, _, _, _, labels, vocab = abc_vocab
    ex = np.concatenate([X[m].reshape(LENGTH, -1) for m in (10, 11, 12)])  # three consecutive segments
    enc = trajectory_encoding(ex, vocab.models, interval=5, horizon=5)
    controller = controller_encoding(enc.labels)
    assert controller[:3] == [int(labels[10]), int(labels[11]), int(labels[12])][: len(controller[:3])]
    postures, _, dead = execute_controller(controller, vocab.models, ex[0])
    assert dead is None
    scale = np.abs(ex).max()
    dev = np.min(np.linalg.norm(postures[:, None] - ex[None], axis=2), axis=1)
    assert np.median(dev) < 0.2 * scale and np.linalg.norm(postures[-1] - ex[-1]) < 0.3 * scale
    assert np.mean(np.linalg.norm(enc.encoded - ex, axis=1)) < 0.2 * scale


def test_encoding_marks_uncovered_postures_unknown(abc_vocab):  # noqa: F811
    *_, vocab = abc_vocab
    far = np.full((30, 6), 50.0)
    enc = trajectory_encoding(far, vocab.models, interval=5, horizon=5)
    assert (enc.labels == -1).all() and np.isinf(enc.scores).all()
    assert controller_encoding(enc.labels) == []
    with pytest.raises(ValueError):
        trajectory_encoding(far, vocab.models, interval=0)


def test_restart_turns_dead_ends_into_new_performances():
    from pdbv.derive.vocabulary import Flowfield

    a = np.linspace(0, 1, 20)[None, :, None] * np.ones((3, 1, 2))
    b = 5 + a  # far from a's end: a has no covered successor
    models = {0: Flowfield().fit(a), 1: Flowfield().fit(b)}
    trans = np.array([[0.0, 1.0], [0.0, 0.0]])  # 1 has no successor at all
    stop = forward_model_synthesis(models, {0: 1.0, 1: 0.0}, trans, 500, max_jump=0.0)
    assert stop.dead_end is not None and "successors [1]" in stop.dead_end["reason"]
    go = forward_model_synthesis(models, {0: 1.0, 1: 0.0}, trans, 500, max_jump=10.0, restart=True)
    assert go.n_frames == 500 and go.dead_end is None and len(go.dead_ends) > 3
    assert go.jumps and all(d > 0 for _, d in go.jumps)
    assert "no successor in the vocabulary" in go.dead_ends[0]["reason"]
