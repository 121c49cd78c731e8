"""Model-based tracking through contact, on the volumes of a real take's capsule body."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import SHARED_DATA, needs_shared_data

from pdbv.capture import VoxelGrid, occupancy, occupied_points
from pdbv.capture.body import capsule_body, limbs_touching
from pdbv.capture.errors import CaptureError
from pdbv.capture.nss import NonlinearSphericalShells
from pdbv.capture.synthetic import capture_volume_of
from pdbv.capture.tracking import (
    TIP_BASES,
    TIPS,
    identify_tips,
    mirrored,
    motion_from_track,
    track_volumes,
)
from pdbv.ingest import canonical_joint_positions, load_bvh, motion_to_bvh, resample, write_bvh
from pdbv.ingest.samples import sample_paths

VOXEL = 0.025


@pytest.fixture(scope="module")
def walk():
    """Eight frames (0.8 s) of the bundled CMU walk 131_01 as ground-truth volumes: in every
    one a forearm or shank touches another limb, and NSS finds five limbs in none."""
    motion = load_bvh(next(p for p in sample_paths() if p.stem == "131_01"))
    motion = resample(motion.with_frames(slice(0, 96)), 10.0).with_frames(slice(0, 8))
    body = capsule_body(motion)
    grid = VoxelGrid.from_bounds(capture_volume_of(body), voxel_size=VOXEL)
    volumes = [occupied_points(occupancy(body, grid, t), grid) for t in range(motion.n_frames)]
    asked: list[int] = []

    def curve_of(t: int):
        asked.append(t)
        return NonlinearSphericalShells().fit_transform(volumes[t])

    return motion, volumes, track_volumes(volumes, VOXEL, curve_of), asked


def test_every_frame_of_a_touching_walk_is_tracked_with_consistent_sides(walk):
    motion, volumes, tracked, asked = walk
    assert limbs_touching(motion, 2 * VOXEL).all()
    assert tracked.positions.shape == (8, len(tracked.model.joints), 3)
    assert np.isfinite(tracked.positions).all() and np.isfinite(tracked.residual).all()
    truth = canonical_joint_positions(motion)
    names = [j for j in tracked.model.joints if j in truth]
    source = np.stack([truth[j] for j in names], axis=1)
    own = np.stack([tracked.positions[:, tracked.model.joints.index(j)] for j in names], axis=1)
    swapped = np.stack([mirrored(tracked.model, p) for p in tracked.positions])
    swapped = np.stack([swapped[:, tracked.model.joints.index(j)] for j in names], axis=1)
    error = np.linalg.norm(own - source, axis=-1).mean(axis=1)
    error_swapped = np.linalg.norm(swapped - source, axis=-1).mean(axis=1)
    # Left is left in every frame (the volume has no face; this take's feet say which way
    # it faces), and the joints follow the source's: measured 41-54 mm per frame (the
    # model's joint centres are an adult's standing proportions, not CMU's skeleton).
    assert np.all(error < error_swapped - 0.05), (error, error_swapped)
    assert error.mean() < 0.06, error
    # The residual is in metres and small against the voxel: the model explains the volume.
    assert np.median(tracked.residual) < VOXEL
    # NSS was asked for the frames the model looked at, each once.
    assert len(asked) == len(set(asked))


def test_the_tracked_motion_is_a_bvh_with_canonical_joints(walk, tmp_path):
    motion, _, tracked, _ = walk
    out = motion_from_track(tracked, frame_rate=10.0)
    assert out.n_frames == 8 and out.metadata["canonical_names"]
    pos = canonical_joint_positions(out)
    assert {"pelvis", "left_knee", "right_wrist", "neck"} <= set(pos)
    # Forward kinematics of the fixed bone lengths lands on the tracked joints (lengths are
    # held softly, so within a few millimetres).
    for name in ("left_ankle", "right_wrist", "head"):
        got = pos[name]
        want = tracked.positions[:, tracked.model.joints.index(name)]
        assert np.abs(got - want).max() < 0.02, name
    path = tmp_path / "tracked.bvh"
    write_bvh(motion_to_bvh(out), path)
    back = load_bvh(path)
    np.testing.assert_allclose(back.joint_positions(), out.joint_positions(), atol=1e-4)


def test_tips_are_named_by_their_shape_and_the_way_the_feet_point():
    points = _arms_out_body()
    leaves = np.array([(0.7, 1.3, 0), (0.1, 0.03, 0.2), (0, 1.7, 0), (-0.1, 0.03, 0.2), (-0.7, 1.3, 0)])
    tips = identify_tips(leaves, points, height=1.72)
    # Facing +z with y up, the left side is +x.
    assert dict(zip(TIPS, map(tuple, tips), strict=True)) == {
        "head_end": (0, 1.7, 0), "left_wrist_end": (0.7, 1.3, 0), "right_wrist_end": (-0.7, 1.3, 0),
        "left_ankle_end": (0.1, 0.03, 0.2), "right_ankle_end": (-0.1, 0.03, 0.2)}
    # With the previous frame's tips, leaves are matched to them instead.
    again = identify_tips(leaves[::-1] + 0.01, points, 1.72, previous=tips)
    np.testing.assert_allclose(again, tips + 0.01)


def test_a_frame_without_a_volume_is_named():
    volumes = [np.zeros((500, 3)), np.zeros((3, 3))]
    with pytest.raises(CaptureError, match="frame 1: the volume has 3 occupied voxels"):
        track_volumes(volumes, VOXEL, lambda t: None)


def test_the_tracked_motion_retargets_to_the_humanoid_without_labelling(walk):
    from pdbv.synthesize.humanoid import on_humanoid
    from pdbv.synthesize.retarget import retarget_metrics, retarget_to_humanoid

    _, _, tracked, _ = walk
    motion = motion_from_track(tracked, frame_rate=10.0)
    assert not on_humanoid(motion)  # so `pdbv imitate` retargets it, by its canonical joints
    humanoid = retarget_to_humanoid(motion)
    assert on_humanoid(humanoid) and humanoid.n_frames == 8
    # Measured: the legs 0.4 cm from the scaled source joints on average.
    assert retarget_metrics(motion, humanoid)["leg_joint_error_mean_m"] < 0.03


def test_frames_drifted_through_before_a_restart_are_tracked_back_from_it(walk):
    from pdbv.capture.tracking import (
        VolumeTrackingParams,
        _frame,
        _FrameFit,
        _repair_behind,
        horizontal_centres,
    )

    _, volumes, tracked, _ = walk
    params = VolumeTrackingParams()
    model = tracked.model
    positions, initialised = tracked.positions.copy(), np.zeros(8, dtype=bool)
    # Frames 0-2 drifted 12 cm sideways; frame 3 was re-initialised onto the volume.
    positions[:3] += np.array([0.12, 0.0, 0.0])
    initialised[3] = True

    def residual_of(t: int) -> float:
        points, tree = _frame(volumes[t], params)
        return _FrameFit(model, points, tree, VOXEL, params).residual(positions[t].ravel())

    residual = np.array([residual_of(t) for t in range(8)])
    assert (residual[:3] > params.reinit_residual * VOXEL).all()
    centres = horizontal_centres(volumes)
    _repair_behind(model, volumes, VOXEL, params, positions, residual, initialised, 3, -1, centres)
    assert (residual[:3] < params.reinit_residual * VOXEL).all(), residual / VOXEL
    # Back on the forward tracking's poses, not 12 cm off (measured 13-26 mm per frame).
    assert np.linalg.norm(positions[:3] - tracked.positions[:3], axis=-1).mean() < 0.03
    # A restart with a well-fitting frame behind it changes nothing.
    before = positions.copy()
    _repair_behind(model, volumes, VOXEL, params, positions, residual, initialised, 6, -1, centres)
    np.testing.assert_array_equal(positions, before)


def _posed_body_volume(model, voxel: float, fold_right_arm: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A body of ``model``'s capsules, arms held out and down (or the right one folded, the
    forearm forward from an elbow held out), legs apart: its occupied voxel centres, its
    limbs' leaves (``TIPS`` order) and its pose."""
    from pdbv.capture.tracking import proportional_model, standing_pose

    pose = standing_pose(model.height, np.zeros(3), np.array([0.0, 0.0, 1.0]))
    j = {name: i for i, name in enumerate(model.joints)}
    # The trunk as long as the model's: all above the chest lowered by what its spine lacks.
    chest = j["chest"]
    drop = proportional_model(model.height).lengths[chest] - model.lengths[chest]
    pose[[j[n] for n in ("chest", "neck", "head", "head_end", "left_shoulder", "right_shoulder")], 1] -= drop
    for side, sign in (("left", 1.0), ("right", -1.0)):
        out = np.array([0.0, -0.6, 0.8 * sign])  # down and out to the side
        out /= np.linalg.norm(out)
        for name in ("elbow", "wrist", "wrist_end"):
            k = j[f"{side}_{name}"]
            pose[k] = pose[model.parents[k]] + model.lengths[k] * out
        spread = np.array([0.0, -1.0, 0.25 * sign])
        spread /= np.linalg.norm(spread)
        for name in ("knee", "ankle"):
            k = j[f"{side}_{name}"]
            pose[k] = pose[model.parents[k]] + model.lengths[k] * spread
        k = j[f"{side}_ankle_end"]
        pose[k] = pose[model.parents[k]] + model.lengths[k] * np.array([1.0, 0.0, 0.0])
    if fold_right_arm:
        k = j["right_elbow"]
        pose[k] = pose[model.parents[k]] + model.lengths[k] * np.array([0.0, -0.5, -0.866])
        for name in ("wrist", "wrist_end"):
            k = j[f"right_{name}"]
            pose[k] = pose[model.parents[k]] + model.lengths[k] * np.array([1.0, 0.0, 0.0])
    # The leaves a radius past the tip joints, away from their limbs' bases: where
    # :func:`tip_targets` reads them as the tips (NSS's leaves lie on the body's surface).
    tip = np.array([j[t] for t in TIPS])
    base = np.array([j[TIP_BASES[t]] for t in TIPS])
    outward = pose[tip] - pose[base]
    leaves = pose[tip] + model.radii[tip][:, None] * outward / np.linalg.norm(outward, axis=1)[:, None]
    return _volume_of_pose(model, pose, voxel), leaves, pose


def _volume_of_pose(model, pose: np.ndarray, voxel: float) -> np.ndarray:
    """The occupied voxel centres (N, 3) of ``model``'s capsules in ``pose`` (J, 3)."""
    from pdbv.capture import CapsuleBody

    bones = model.bones
    body = CapsuleBody([model.joints[b] for b in bones], pose[None, model.parents[bones]], pose[None, bones],
                       model.radii[bones])
    grid = VoxelGrid.from_bounds(capture_volume_of(body), voxel_size=voxel)
    return occupied_points(occupancy(body, grid, 0), grid)


def _adult_posed_body():
    """The adult proportions' model at 1.7 m and its posed body (:func:`_posed_body_volume`)."""
    from pdbv.capture.tracking import proportional_model

    model = proportional_model(1.7)
    return (model, *_posed_body_volume(model, VOXEL))


def test_the_arms_length_shoulders_width_and_trunk_are_chosen_from_the_volume():
    from pdbv.capture.tracking import VolumeTrackingParams, choose_sizes, proportional_model

    params = VolumeTrackingParams()
    # The adult with a short trunk, a body with long arms, narrower shoulders and a shorter
    # trunk, and one with short arms and narrow shoulders (as the Bandai Namco skeletons are
    # against the adult proportions): the arms and the trunk read exactly, the width within
    # a step of the grid (measured: exactly, one step wide, one step wide: the wider
    # shoulders' fit leaves 2-4 of its 800 samples fewer outside, the search's noise; it read
    # exactly while the head's capsule stood a radius above the crown, benchmarks/README.md,
    # session 28).
    for truth in ({"arm": 1.0, "shoulder": 1.0, "trunk": 0.8}, {"arm": 1.2, "shoulder": 0.8, "trunk": 0.9},
                  {"arm": 0.7, "shoulder": 0.6, "trunk": 1.0}):
        model = proportional_model(1.7, arm_scale=truth["arm"], shoulder_scale=truth["shoulder"],
                                   trunk_scale=truth["trunk"])
        occupied, tips, _ = _posed_body_volume(model, VOXEL)
        scales, shares = choose_sizes(1.7, [(occupied, tips)], VOXEL, params)
        assert (scales["arm"], scales["trunk"]) == (truth["arm"], truth["trunk"]), shares
        assert abs(scales["shoulder"] - truth["shoulder"]) <= 0.2 + 1e-9, shares
        outside, uncovered = shares[tuple(scales[k] for k in ("arm", "shoulder", "trunk"))]
        assert 0.0 <= uncovered <= outside < 0.1, shares
    # In one round the width is read at the starting arms (0.8) and trunk (1.0), and the
    # adult with a short trunk reads 1.2 there, and its trunk 0.9 (measured). The later
    # rounds read them again at the arms and trunk chosen.
    occupied, tips, _ = _posed_body_volume(proportional_model(1.7, trunk_scale=0.8), VOXEL)
    once, _ = choose_sizes(1.7, [(occupied, tips)], VOXEL, dataclasses.replace(params, size_rounds=1))
    assert once != {"arm": 1.0, "shoulder": 1.0, "trunk": 0.8}, once


def test_a_frame_left_poorly_fitted_is_fitted_again_to_the_limbs_nss_shows(walk):
    from pdbv.capture.tracking import VolumeTrackingParams, _frame, _FrameFit, _refit_poor

    _, volumes, tracked, _ = walk
    # A threshold the walk's well-fitted frames (0.15-0.26 voxels) pass and a lost arm does not.
    params = VolumeTrackingParams(reinit_residual=1.0)
    model = tracked.model
    positions, residual, initialised = tracked.positions.copy(), tracked.residual.copy(), tracked.initialised.copy()
    arm = [model.joints.index(f"left_{b}") for b in ("elbow", "wrist", "wrist_end")]
    positions[7, arm] += np.array([0.4, 0.0, 0.0])  # the last frame's left arm 40 cm out of the body
    points, tree = _frame(volumes[7], params)
    residual[7] = _FrameFit(model, points, tree, VOXEL, params).residual(positions[7].ravel())
    assert residual[7] > params.reinit_residual * VOXEL
    curves = {}

    def curve_of(t: int):
        curves[t] = NonlinearSphericalShells().fit_transform(volumes[t])
        return curves[t]

    before = positions.copy()
    _refit_poor(model, volumes, VOXEL, params, positions, residual, initialised, curve_of)
    # NSS sees three limbs in this frame: their tips pull the arm back (measured: 0.17
    # voxels, the tracked frame's own 0.16; joints 2.2 cm from the tracked pose on average).
    assert list(curves) == [7] and len(curves[7].leaves) == 3
    assert initialised[7] and residual[7] < 0.5 * VOXEL
    assert np.linalg.norm(positions[7] - tracked.positions[7], axis=1).mean() < 0.04
    np.testing.assert_array_equal(positions[:7], before[:7])
    # With fewer leaves than ``partial_leaves`` the frame is left as it is.
    positions[7, arm] += np.array([0.4, 0.0, 0.0])
    residual[7], initialised[7] = 2 * VOXEL, False
    stuck = positions.copy()
    _refit_poor(model, volumes, VOXEL, dataclasses.replace(params, partial_leaves=4), positions, residual,
                initialised, curve_of)
    np.testing.assert_array_equal(positions, stuck)
    assert not initialised[7]


def _arms_out_body():
    """A head ball on a trunk, two thin arms out to the sides, feet pointing to +z; its voxels."""
    from pdbv.capture import CapsuleBody

    grid = VoxelGrid.from_bounds(np.array([[-1.0, -0.1, -1.0], [1.0, 1.9, 1.0]]), voxel_size=0.02)
    segs = [((0, 0.9, 0), (0, 1.45, 0), 0.13), ((0, 1.5, 0), (0, 1.62, 0), 0.1),
            ((0.15, 1.4, 0), (0.7, 1.3, 0), 0.035), ((-0.15, 1.4, 0), (-0.7, 1.3, 0), 0.035),
            ((0.1, 0.9, 0), (0.1, 0.05, 0), 0.06), ((-0.1, 0.9, 0), (-0.1, 0.05, 0), 0.06),
            ((0.1, 0.03, 0), (0.1, 0.03, 0.2), 0.03), ((-0.1, 0.03, 0), (-0.1, 0.03, 0.2), 0.03)]
    body = CapsuleBody([str(i) for i in range(len(segs))], np.array([[s[0] for s in segs]], float),
                       np.array([[s[1] for s in segs]], float), np.array([s[2] for s in segs], float))
    return occupied_points(occupancy(body, grid, 0), grid)


def test_tips_are_named_from_the_head_and_feet_when_a_hand_is_unseen():
    from pdbv.capture.tracking import shoulder_line

    points = _arms_out_body()
    # Head and feet only (the hands on the trunk): the hands are not named.
    tips = identify_tips(np.array([(0.1, 0.03, 0.2), (0, 1.7, 0), (-0.1, 0.03, 0.2)]), points, 1.72)
    np.testing.assert_allclose(tips[[0, 3, 4]], [(0, 1.7, 0), (0.1, 0.03, 0.2), (-0.1, 0.03, 0.2)])
    assert np.isnan(tips[[1, 2]]).all()
    # One hand seen: named by the side of the head it is on (+x is left, facing +z).
    tips = identify_tips(np.array([(0.1, 0.03, 0.2), (0, 1.7, 0), (-0.7, 1.3, 0), (-0.1, 0.03, 0.2)]), points, 1.72)
    np.testing.assert_allclose(tips[2], (-0.7, 1.3, 0))
    assert np.isnan(tips[1]).all()
    # The feet together, one leaf for both: a low hand is not taken for a foot, and no foot is named.
    tips = identify_tips(np.array([(0.7, 0.4, 0), (0, 0.03, 0.2), (0, 1.7, 0), (-0.7, 1.3, 0)]), points, 1.72)
    assert np.isnan(tips[3:]).all()
    np.testing.assert_allclose(tips[0], (0, 1.7, 0))
    assert {tuple(tips[1]), tuple(tips[2])} == {(0.7, 0.4, 0), (-0.7, 1.3, 0)}
    # The shoulders' line is the chest band's widest axis, here x (the arms out).
    assert abs(shoulder_line(points, 1.72)[0]) > 0.99


@pytest.fixture(scope="module")
def dance_at_rest():
    """The first frames of the Bandai Namco dance as ground-truth volumes, with NSS's curves:
    the arms hang on the trunk and one foot steps forward, so NSS finds three leaves in every
    frame (head and feet)."""
    path = SHARED_DATA / "bandai-namco-1" / "dataset-1_dance-short_normal_001.bvh"
    motion = resample(load_bvh(path).with_frames(slice(0, 12)), 10.0).with_frames(slice(0, 4))
    body = capsule_body(motion)
    grid = VoxelGrid.from_bounds(capture_volume_of(body), voxel_size=VOXEL)
    volumes = [occupied_points(occupancy(body, grid, t), grid) for t in range(motion.n_frames)]
    return motion, volumes, [NonlinearSphericalShells().fit_transform(v) for v in volumes]


def _joint_errors(tracked, motion) -> np.ndarray:
    """Each tracked joint's distance to the source's (frames, joints), metres."""
    truth = canonical_joint_positions(motion)
    names = [j for j in tracked.model.joints if j in truth]
    return np.linalg.norm(np.stack([tracked.positions[:, tracked.model.joints.index(j)] for j in names], axis=1)
                          - np.stack([truth[j] for j in names], axis=1), axis=-1)


@needs_shared_data
def test_a_take_that_never_shows_five_limbs_is_tracked_from_its_head_and_feet(dance_at_rest):
    """The model is started from the head and feet, facing along the chest's widest axis (the
    whole volume's is the legs')."""
    motion, volumes, curves = dance_at_rest
    assert all(len(c.leaves) < 5 for c in curves)
    error = _joint_errors(track_volumes(volumes, VOXEL, lambda t: curves[t]), motion)
    # Measured 0.035 m (0.053 when this test was written); started standing along the whole volume's widest
    # axis (the legs' stride), as before, 0.248 m.
    assert error.mean() < 0.07, error.mean(axis=1)


@needs_shared_data
def test_a_curve_with_more_leaves_than_the_body_has_tips_is_not_read_for_them(dance_at_rest):
    """NSS can split a leaf off a limb (six leaves; in the carved run from ../shared/data it
    does). Where no frame shows five, the frames with the most leaves start the model: one with
    more than five was taken first and its tips could not be named."""
    from pdbv.capture.nss import SkeletonCurve

    motion, volumes, curves = dance_at_rest
    curves = list(curves)
    c = curves[1]
    # Three more leaves, each hung from the root half-way to one of the curve's own leaves.
    extra = c.points[0] + 0.5 * (c.points[c.leaves[:3]] - c.points[0])
    curves[1] = SkeletonCurve(np.vstack([c.points, extra]), np.vstack([c.intrinsic, c.intrinsic[c.leaves[:3]]]),
                              np.concatenate([c.parents, [0, 0, 0]]), np.concatenate([c.shells, c.shells[c.leaves[:3]]]),
                              np.concatenate([c.sizes, [1, 1, 1]]))
    assert len(curves[1].leaves) == len(c.leaves) + 3 >= 6
    error = _joint_errors(track_volumes(volumes, VOXEL, lambda t: curves[t]), motion)
    # Measured 0.036 m (0.035 without the extra leaves); before the fix the take raised.
    assert error.mean() < 0.07, error.mean(axis=1)


def test_a_folded_elbow_started_on_the_wrong_side_is_turned_back():
    from scipy.spatial.transform import Rotation

    from pdbv.capture.tracking import (
        VolumeTrackingParams,
        _fit,
        _frame,
        proportional_model,
        turn_elbows,
    )

    model = proportional_model(1.7)
    occupied, _, pose = _posed_body_volume(model, VOXEL, fold_right_arm=True)
    params = VolumeTrackingParams()
    j = {name: i for i, name in enumerate(model.joints)}
    s, e, w = j["right_shoulder"], j["right_elbow"], j["right_wrist"]
    # The elbow turned half a turn about the shoulder-wrist line: the arm bent the other way,
    # which the fit settles into (a local minimum: the elbow stays 0.24 m off, measured).
    axis = (pose[w] - pose[s]) / np.linalg.norm(pose[w] - pose[s])
    wrong = pose.copy()
    wrong[e] = pose[s] + Rotation.from_rotvec(np.pi * axis).apply(pose[e] - pose[s])
    frame = _frame(occupied, params)
    settled, settled_residual = _fit(model, frame, VOXEL, wrong, params, previous=wrong)
    turned, residual = turn_elbows(model, frame, settled, VOXEL, params)
    assert np.linalg.norm(settled[e] - pose[e]) > 0.15
    # Measured: 0.08 m off, the residual from 0.38 to 0.12 voxels.
    assert np.linalg.norm(turned[e] - pose[e]) < 0.12
    assert residual < 0.5 * settled_residual


def test_each_fit_starts_from_the_previous_pose_carried_by_the_volumes_shift():
    from pdbv.capture.tracking import VolumeTrackingParams, proportional_model

    model = proportional_model(1.7)
    occupied, _, _ = _posed_body_volume(model, VOXEL)
    # A body sliding 20 cm a frame (a walker at 3 m/s filmed at 15 frames a second).
    shift = np.array([0.2, 0.0, 0.0])
    volumes = [occupied + k * shift for k in range(4)]
    curves = [NonlinearSphericalShells().fit_transform(v) for v in volumes]
    followed = track_volumes(volumes, VOXEL, lambda t: curves[t], model=model)
    left_behind = track_volumes(volumes, VOXEL, lambda t: curves[t], model=model,
                                params=dataclasses.replace(VolumeTrackingParams(), follow_volume=False,
                                                           restart_ratio=np.inf))
    moved = followed.positions - followed.positions[:1]
    expected = np.arange(4)[:, None, None] * shift
    assert np.abs(moved - expected).max() < 0.005
    # Measured: 0.05 voxels in every frame carried along; started where it was, 0.26-0.31
    # (without the restarts from NSS, which would rescue those frames).
    assert followed.residual.max() < 0.1 * VOXEL
    assert left_behind.residual[1:].min() > 2 * followed.residual.max()


def test_a_restart_from_nss_reads_the_feet_both_ways_and_keeps_what_the_volume_says():
    from pdbv.capture.tracking import (
        VolumeTrackingParams,
        _frame,
        _pulled_fit,
        restart_from_leaves,
    )

    model, occupied, tips, pose = _adult_posed_body()
    params = VolumeTrackingParams()
    j = {name: i for i, name in enumerate(model.joints)}
    leg = {side: [j[f"{side}_{k}"] for k in ("knee", "ankle", "ankle_end")] for side in ("left", "right")}
    # The previous frame left the right leg lying on the left one (a swinging leg left
    # behind) and the left a little towards the right foot: matched by distance, the left
    # foot's leaf goes to the right leg and the right foot's to the left. (Not exactly on it:
    # two coincident legs make the pull's normal equations singular, and the fit then goes
    # where rounding sends it.)
    previous = pose.copy()
    previous[leg["right"]] = pose[leg["left"]] + 0.01 * (pose[leg["right"]] - pose[leg["left"]])
    previous[leg["left"]] = pose[leg["left"]] + 0.03 * (pose[leg["right"]] - pose[leg["left"]])
    curve = NonlinearSphericalShells().fit_transform(occupied)
    assert len(curve.leaves) == 5
    leaves = curve.points[curve.leaves]
    frame = _frame(occupied, params)
    tip_index = np.array([model.joints.index(t) for t in TIPS])
    matched = identify_tips(leaves, occupied, model.height, 1, previous[tip_index])
    crossed, crossed_residual = _pulled_fit(model, frame, occupied, matched, model.height, VOXEL, params, 1,
                                            start=previous)
    restarted, residual = restart_from_leaves(model, frame, occupied, leaves, previous, VOXEL, params)
    feet = [j["left_ankle_end"], j["right_ankle_end"]]
    # Measured: matched by distance alone each foot ends 0.58 m off, on the other's leaf, at
    # 0.65 voxels; read both ways, 0.01-0.02 m off at 0.06.
    assert np.linalg.norm(crossed[feet] - pose[feet], axis=1).min() > 0.15
    assert np.linalg.norm(restarted[feet] - pose[feet], axis=1).max() < 0.05
    assert residual < crossed_residual


def test_the_head_is_the_leaf_with_most_volume_about_it_in_the_upper_half():

    model, occupied, tips, pose = _adult_posed_body()
    j = model.joints.index
    # A leaf NSS made between the thighs, in place of a hand: more volume about it (270
    # voxels, measured) than about the head (238), but below half the volume's span.
    crotch = 0.5 * (pose[j("left_hip")] + pose[j("right_hip")]) - np.array([0.0, 0.05, 0.0])
    heights = occupied[:, 1] - occupied[:, 1].min()
    assert crotch[1] - occupied[:, 1].min() < 0.5 * heights.max()
    near = [int((np.linalg.norm(occupied - p, axis=1) < 0.06 * model.height).sum()) for p in (crotch, tips[0])]
    assert near[0] > near[1]
    leaves = np.array([tips[0], tips[1], crotch, tips[3], tips[4]])
    np.testing.assert_allclose(identify_tips(leaves, occupied, model.height)[0], tips[0])


def test_a_standing_start_reads_the_feet_both_ways_even_when_the_guess_is_not_twisted():
    from pdbv.capture.tracking import (
        VolumeTrackingParams,
        _frame,
        _pulled_fit,
        _start_pose,
        exchanged_feet,
        trunk_twist,
    )

    model, occupied, tips, pose = _adult_posed_body()
    params = VolumeTrackingParams()
    frame = _frame(occupied, params)
    feet = [model.joints.index("left_ankle_end"), model.joints.index("right_ankle_end")]
    # The feet's leaves given the wrong way round: fitted as given, the legs cross under a
    # trunk within the twist limit, which alone would not have asked for the other reading.
    crossed, _ = _pulled_fit(model, frame, occupied, exchanged_feet(tips), model.height, VOXEL, params, 1)
    assert trunk_twist(model, crossed) <= params.max_trunk_twist
    assert np.linalg.norm(crossed[feet] - pose[feet], axis=1).min() > 0.15
    started, _ = _start_pose(model, frame, occupied, exchanged_feet(tips), model.height, VOXEL, params, 1)
    assert np.linalg.norm(started[feet] - pose[feet], axis=1).max() < 0.05


def test_a_poorly_fitted_frame_is_fitted_again_from_the_pose_carried_on_at_its_velocity():
    from scipy.spatial.transform import Rotation

    from pdbv.capture.tracking import VolumeTrackingParams, _fit, _frame, _retry_poor

    model, _, _, pose = _adult_posed_body()
    params = dataclasses.replace(VolumeTrackingParams(), retry_legs_exchanged=False)
    j = model.joints.index
    leg, hip, ankle = [j(f"left_{k}") for k in ("knee", "ankle", "ankle_end")], j("left_hip"), j("left_ankle")

    def swung(degrees: float) -> np.ndarray:
        # The left leg turned fore or aft about the hip (about the body's left-right axis).
        turned = pose.copy()
        turned[leg] = pose[hip] + Rotation.from_rotvec(np.radians(degrees) * np.array([0.0, 0.0, 1.0])).apply(
            pose[leg] - pose[hip])
        return turned

    # A stride at 15 frames a second: the leg 60 degrees behind, down, 60 degrees ahead.
    positions = np.stack([swung(-60.0), swung(0.0), swung(60.0)])
    frame = _frame(_volume_of_pose(model, positions[2], VOXEL), params)
    held, held_residual = _fit(model, frame, VOXEL, positions[1], params, previous=positions[1])
    carried, residual = _retry_poor(model, frame, VOXEL, params, positions, np.zeros((3, 3)), 2, 1, 0,
                                    positions[1], held, held_residual)
    # Measured: fitted from where it was the ankle ends 0.64 m off (1.5 voxels); carried on
    # at the leg's velocity, 0.10 m (0.27).
    assert np.linalg.norm(held[ankle] - positions[2, ankle]) > 0.4
    assert np.linalg.norm(carried[ankle] - positions[2, ankle]) < 0.15
    assert residual < 0.5 * held_residual
    # Without the retry the poor fit stands.
    off = dataclasses.replace(params, retry_moving=False)
    kept = _retry_poor(model, frame, VOXEL, off, positions, np.zeros((3, 3)), 2, 1, 0, positions[1], held,
                       held_residual)
    np.testing.assert_array_equal(kept[0], held)


def test_a_poorly_fitted_frame_is_fitted_again_with_the_legs_exchanged():
    from pdbv.capture.tracking import (
        VolumeTrackingParams,
        _fit,
        _frame,
        _retry_poor,
        exchanged_legs,
    )

    model, occupied, _, pose = _adult_posed_body()
    params = dataclasses.replace(VolumeTrackingParams(), retry_moving=False)
    feet = [model.joints.index("left_ankle_end"), model.joints.index("right_ankle_end")]
    # The last pose followed each leg with the other (a leg swung through past the other),
    # and the body has since moved 3 cm forward.
    previous = exchanged_legs(model, pose) - np.array([0.03, 0.0, 0.0])
    frame = _frame(occupied, params)
    crossed, crossed_residual = _fit(model, frame, VOXEL, previous, params, previous=previous)
    fitted, residual = _retry_poor(model, frame, VOXEL, params, np.stack([pose] * 3), np.zeros((3, 3)), 2, 1, 0,
                                   previous, crossed, crossed_residual)
    # Measured: fitted from there each foot ends 0.58 m off, on the other's (0.27 voxels);
    # from the legs exchanged, 0.02 m off (0.07).
    assert np.linalg.norm(crossed[feet] - pose[feet], axis=1).min() > 0.3
    assert np.linalg.norm(fitted[feet] - pose[feet], axis=1).max() < 0.05
    assert residual < 0.5 * crossed_residual


def test_a_hand_folded_back_on_its_forearm_is_fitted_again_from_straight():
    from scipy.spatial.transform import Rotation

    from pdbv.capture.tracking import (
        VolumeTrackingParams,
        _fit,
        _frame,
        hand_bend,
        straighten_hands,
    )

    model, occupied, _, pose = _adult_posed_body()
    params = VolumeTrackingParams()
    j = model.joints.index
    elbow, wrist, end = j("left_elbow"), j("left_wrist"), j("left_wrist_end")
    # The left hand turned 160 degrees about the wrist, back along its forearm.
    axis = np.cross(pose[wrist] - pose[elbow], [0.0, 0.0, 1.0])
    folded = pose.copy()
    folded[end] = pose[wrist] + Rotation.from_rotvec(np.radians(160.0) * axis / np.linalg.norm(axis)).apply(
        pose[end] - pose[wrist])
    frame = _frame(occupied, params)
    held, held_residual = _fit(model, frame, VOXEL, folded, params, previous=folded)
    fitted, residual = straighten_hands(model, frame, VOXEL, params, held, held_residual)
    # Measured: fitted from there the hand stays folded (167 degrees), its end 0.31 m off (0.26
    # voxels); fitted again from straight, 6 degrees and 0.04 m (0.07).
    assert hand_bend(model, held, "left") > 150.0 and np.linalg.norm(held[end] - pose[end]) > 0.2
    assert hand_bend(model, fitted, "left") < 20.0 and np.linalg.norm(fitted[end] - pose[end]) < 0.06
    assert residual < 0.5 * held_residual
    # A pose with both hands straight is left as it is; with the limit at 180, so is a folded one.
    np.testing.assert_array_equal(straighten_hands(model, frame, VOXEL, params, pose, 0.0)[0], pose)
    never = dataclasses.replace(params, max_hand_bend=180.0)
    np.testing.assert_array_equal(straighten_hands(model, frame, VOXEL, never, held, held_residual)[0], held)



def test_a_leaf_on_the_bodys_surface_sets_its_tip_a_capsules_radius_inside():
    from pdbv.capture.tracking import STANDING, proportional_model, standing_pose, tip_targets

    model = proportional_model(1.7)
    pose = standing_pose(1.7, np.zeros(3), np.array([0.0, 0.0, 1.0]))
    j = model.joints.index
    head, hand = j("head_end"), j("left_wrist_end")
    # Standing, the head's capsule reaches the crown (1.0 of the height) and no higher.
    assert pose[head, 1] + model.radii[head] == pytest.approx(1.7 * 1.0)
    assert STANDING["head_end"][1] < 1.0
    # NSS's leaf on the crown puts the head's tip joint there, a radius below it; a leaf past
    # the raised left hand puts the hand's tip a hand's radius back towards the shoulder.
    up = np.array([0.0, 1.0, 0.0])
    raised = pose.copy()
    raised[hand] = pose[j("left_shoulder")] + 0.7 * up
    leaves = np.array([[0.0, 1.7, 0.0], raised[hand] + model.radii[hand] * up])
    targets = tip_targets(model, raised, np.array([head, hand]), leaves)
    np.testing.assert_allclose(targets, np.array([pose[head], raised[hand]]), atol=1e-12)
