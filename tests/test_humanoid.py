"""Imitation by the pybullet humanoid (DIRECT mode only): replay, pinned PD tracking, falls."""

from __future__ import annotations

import numpy as np
import pytest

from ingest import deepmimic_clips, load_bvh, read_deepmimic
from ingest.samples import sample_paths
from synthesize.errors import SynthesizeError
from synthesize.humanoid import TrackingParams, track


@pytest.fixture(scope="module")
def walk():
    return read_deepmimic(deepmimic_clips()["walk"])


def test_replay_reproduces_the_reference_exactly(walk):
    r = track(walk, TrackingParams(mode="replay"))
    assert r.metrics["max_joint_error_rad"] < 1e-6
    # pybullet's link frames are where our forward kinematics puts the joints.
    assert np.abs(r.link_positions - r.reference_positions).max() < 1e-6


def test_pinned_stable_pd_tracks_the_deepmimic_walk(walk):
    m = track(walk, TrackingParams(mode="pinned")).metrics
    # Measured: 0.037 rad mean joint error, 3.2 cm mean end-effector error.
    assert m["mean_joint_error_rad"] < 0.05 and m["mean_end_effector_error_m"] < 0.04
    assert m["root_error_m"] < 0.03 and m["time_to_fall_s"] is None


def test_free_base_without_assist_falls_and_is_detected(walk):
    m = track(walk, TrackingParams(mode="free")).metrics
    assert m["time_to_fall_s"] is not None and m["time_to_fall_s"] < walk.duration
    assisted = track(walk, TrackingParams(mode="free", root_assist=300.0)).metrics
    assert 0 < assisted["max_assist_force_n"] <= 300.0 + 1e-9


def test_other_skeletons_need_retargeting_first():
    with pytest.raises(SynthesizeError, match="retarget"):
        track(load_bvh(sample_paths()[0]))
    with pytest.raises(SynthesizeError, match="mode"):
        track(read_deepmimic(deepmimic_clips()["walk"]), TrackingParams(mode="fly"))
