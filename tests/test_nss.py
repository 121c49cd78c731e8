"""Nonlinear spherical shells on synthetic bodies: human poses, a non-human tree, noise."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SHARED_DATA, needs_shared_data

from pdbv.capture import CapsuleBody, VoxelGrid, occupancy, occupied_points
from pdbv.capture.nss import NonlinearSphericalShells, SkeletonCurve, thin_points
from pdbv.capture.synthetic import capture_volume_of
from pdbv.ingest import load_bvh


def _body(segments) -> CapsuleBody:
    a = np.array([s[0] for s in segments], float)[None]
    b = np.array([s[1] for s in segments], float)[None]
    return CapsuleBody([str(i) for i in range(len(segments))], a, b, np.array([s[2] for s in segments], float))


PELVIS, CHEST, NECK, HEAD = (0, 1.0, 0), (0, 1.35, 0), (0, 1.5, 0), (0, 1.75, 0)
STAR = _body([(PELVIS, CHEST, .13), (CHEST, NECK, .06), (NECK, HEAD, .09),
              ((-.17, 1.42, 0), (-.55, 1.75, 0), .05), ((-.55, 1.75, 0), (-.8, 2.0, 0), .04),
              ((.17, 1.42, 0), (.55, 1.75, 0), .05), ((.55, 1.75, 0), (.8, 2.0, 0), .04),
              ((-.1, .95, 0), (-.3, .5, 0), .08), ((-.3, .5, 0), (-.45, .06, 0), .055),
              ((.1, .95, 0), (.3, .5, 0), .08), ((.3, .5, 0), (.45, .06, 0), .055)])
# An elbow bent across the body, the other arm raised, a knee lifted forward.
BENT = _body([(PELVIS, CHEST, .13), (CHEST, NECK, .06), (NECK, HEAD, .09),
              ((-.17, 1.42, 0), (-.35, 1.15, .1), .05), ((-.35, 1.15, .1), (-.1, 1.2, .4), .04),
              ((.17, 1.42, 0), (.45, 1.6, 0), .05), ((.45, 1.6, 0), (.5, 1.95, .05), .04),
              ((-.1, .95, 0), (-.12, .5, 0), .08), ((-.12, .5, 0), (-.14, .06, 0), .055),
              ((.1, .95, 0), (.2, .85, .4), .08), ((.2, .85, .4), (.22, .4, .5), .055)])
STAR_TIPS = np.array([(0, 1.84, 0), (-.84, 2.03, 0), (.84, 2.03, 0), (-.47, .01, 0), (.47, .01, 0)])
# Not a human: a hub with three arms, one of which forks.
HUB = (0, 1, 0)
TREE = _body([(HUB, (.7, 1, 0), .06), (HUB, (-.35, 1, .6), .06), (HUB, (-.35, 1, -.6), .06),
              ((.7, 1, 0), (1.1, 1.3, 0), .05), ((.7, 1, 0), (1.1, .7, 0), .05), (HUB, (0, 1.05, 0), .12)])


def _points(body: CapsuleBody, voxel: float = 0.02) -> np.ndarray:
    grid = VoxelGrid.from_bounds(capture_volume_of(body), voxel_size=voxel)
    return occupied_points(occupancy(body, grid, 0), grid)


@pytest.mark.parametrize("body", [STAR, BENT], ids=["star", "bent"])
def test_human_poses_give_five_leaves_and_one_root(body):
    curve = NonlinearSphericalShells().fit_transform(_points(body))
    kinds = curve.kinds()
    assert kinds.count("leaf") == 5 and kinds.count("root") == 1 and kinds[0] == "root"
    assert np.all(curve.parents[1:] >= 0) and np.all(curve.parents[1:] < len(curve.parents))


def test_star_leaves_are_at_the_limb_tips():
    curve = NonlinearSphericalShells().fit_transform(_points(STAR))
    from scipy.optimize import linear_sum_assignment

    d = np.linalg.norm(curve.points[curve.leaves][:, None] - STAR_TIPS[None], axis=-1)
    rows, cols = linear_sum_assignment(d)
    # Measured: about 40 mm (the mean of a leaf cluster's outer half sits inside the tip).
    assert d[rows, cols].max() < 0.07, d[rows, cols]


def test_a_non_human_tree_keeps_its_own_topology():
    curve = NonlinearSphericalShells().fit_transform(_points(TREE))
    kinds = curve.kinds()
    assert kinds.count("leaf") == 4
    # As an unrooted tree: two nodes of degree 3 (the hub and the fork); the root may sit on
    # a straight link (the seed's over-segmentation at the root).
    degree = np.bincount(curve.parents[curve.parents >= 0], minlength=len(kinds)) + (curve.parents >= 0)
    assert (degree == 3).sum() == 2 and (degree >= 4).sum() == 0


def test_noise_and_holes_stay_within_bounds():
    rng = np.random.default_rng(0)
    pts = _points(STAR)
    holes = pts[rng.random(len(pts)) > 0.05]                       # 5% of the voxels missing
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    noise = rng.uniform(lo, hi, (40, 3))                           # stray voxels in the volume
    curve = NonlinearSphericalShells().fit_transform(np.concatenate([holes, noise]))
    assert curve.kinds().count("leaf") == 5


def test_knn_neighbourhoods_work_too_and_exact_isomap():
    curve = NonlinearSphericalShells(neighborhood="knn", n_neighbors=12, landmarks=None,
                                     max_points=1500).fit_transform(_points(STAR))
    assert curve.kinds().count("leaf") == 5


def test_thinning_keeps_voxel_centres_and_bounds_the_count():
    pts = _points(STAR)
    same, cells, cell = thin_points(pts, len(pts))
    np.testing.assert_allclose(np.sort(same, axis=0), np.sort(pts, axis=0))
    assert cell == pytest.approx(0.02)
    fewer, _, _ = thin_points(pts, 1000)
    assert len(fewer) <= 1000


def test_skeleton_curve_table_round_trip():
    curve = NonlinearSphericalShells().fit_transform(_points(BENT))
    back = SkeletonCurve.from_table(curve.to_table(frame=3))
    np.testing.assert_allclose(back.points, curve.points)
    assert back.kinds() == curve.kinds() and len(curve.branches()) >= 5


def test_too_few_points_is_an_error():
    with pytest.raises(ValueError, match="too few"):
        NonlinearSphericalShells().fit(np.zeros((5, 3)))


def _waving(frames: int = 16) -> list[CapsuleBody]:
    """The star body waving its right arm (the elbow bending 40-100 degrees) and swinging its
    left leg (the knee bending 30-80 degrees)."""
    out = []
    for t in range(frames):
        a = 0.6 * np.sin(2 * np.pi * t / frames)
        segs = []
        for seg in [(PELVIS, CHEST, .13), (CHEST, NECK, .06), (NECK, HEAD, .09),
                    ((-.17, 1.42, 0), (-.55, 1.75, 0), .05), ((-.55, 1.75, 0), (-.8, 2.0, 0), .04),
                    ((-.1, .95, 0), (-.3, .5, 0), .08), ((-.3, .5, 0), (-.45, .06, 0), .055)]:
            segs.append(seg)
        shoulder = np.array([.17, 1.42, 0])
        elbow = shoulder + 0.45 * np.array([np.cos(a), np.sin(a), 0])
        e = a + 0.7 + 0.5 * (1 + np.sin(2 * np.pi * t / frames))
        hand = elbow + 0.35 * np.array([np.cos(e), np.sin(e), 0])
        hip = np.array([.1, .95, 0])
        knee = hip + 0.45 * np.array([np.sin(0.25 + 0.3 * a), -np.cos(0.25 + 0.3 * a), 0])
        k = 0.25 + 0.3 * a - 0.5 - 0.45 * (1 + np.cos(2 * np.pi * t / frames))
        foot = knee + 0.44 * np.array([np.sin(k), -np.cos(k), 0])
        segs += [(shoulder, elbow, .05), (elbow, hand, .04), (hip, knee, .08), (knee, foot, .055)]
        out.append(_body(segs))
    return out


def test_model_and_motion_capture_recovers_the_moving_body(tmp_path):
    from pdbv.capture.model import capture_motion, matched_joint_errors
    from pdbv.ingest import load_bvh, motion_to_bvh, write_bvh

    bodies = _waving()
    curves = [NonlinearSphericalShells().fit_transform(_points(b)) for b in bodies]
    assert all(len(c.leaves) == 5 for c in curves)
    motion, model, maps = capture_motion(curves, frame_rate=15.0)
    # Five limbs, each seen in every frame.
    assert sum(1 for m in range(len(model.parents)) if m not in model.parents) == 5
    assert all(all(x is not None for x in mp) for mp in maps)
    pos = motion.joint_positions()
    # The bending elbow and knee are found: a derived joint near each in every frame
    # (measured: 31 and 53 mm on average).
    for index, bound in ((-4, 0.05), (-2, 0.08)):
        true = np.array([b.ends[0][index] for b in bodies])
        assert np.linalg.norm(pos - true[:, None], axis=2).min(axis=1).mean() < bound
    truth = np.stack([np.concatenate([b.starts[0], b.ends[0]]) for b in bodies])
    # The waving arm's elbow bends: some derived joint angle varies over the frames.
    angles = 2 * np.arccos(np.clip(np.abs(motion.rotations[..., 3]), 0, 1))
    assert np.ptp(angles, axis=0).max() > 0.5
    path = tmp_path / "waving.bvh"
    write_bvh(motion_to_bvh(motion), path)
    back = load_bvh(path)  # --units auto reads the unit pdbv wrote (cm for a model it derived)
    np.testing.assert_allclose(back.joint_positions(), pos, atol=1e-4)
    assert matched_joint_errors(pos, truth).shape == (len(bodies),)


def test_a_captured_five_limb_model_is_labelled_and_retargets_to_the_humanoid():
    from pdbv.capture.model import capture_motion, human_joint_positions
    from pdbv.synthesize.retarget import retarget_metrics, retarget_to_humanoid

    bodies = _waving(frames=10)
    curves = [NonlinearSphericalShells().fit_transform(_points(b)) for b in bodies]
    motion, _, _ = capture_motion(curves, frame_rate=15.0)
    pos = human_joint_positions(motion)
    # Facing +z in a y-up rig, the left side is +x: the waving arm and the swinging leg.
    assert np.all(pos["left_wrist"][:, 0] > 0.3) and np.all(pos["right_wrist"][:, 0] < -0.3)
    left_foot = np.array([b.ends[0][-1] for b in bodies])
    right_foot = np.array([b.ends[0][6] for b in bodies])
    assert np.all(np.linalg.norm(pos["left_ankle"] - left_foot, axis=1) < np.linalg.norm(pos["left_ankle"] - right_foot, axis=1))
    # The ankle sits at 0.9 of the leg from where it parts, about 9 cm above the sole (measured;
    # up to 23 cm in the last frames, where the low-pass has fewer neighbours).
    assert np.all(np.linalg.norm(pos["right_ankle"] - right_foot, axis=1) < 0.3)
    assert np.all(pos["head"][:, 1] > pos["neck"][:, 1]) and np.all(pos["neck"][:, 1] > pos["pelvis"][:, 1])
    assert np.all(pos["left_knee"][:, 1] < pos["left_hip"][:, 1])
    humanoid = retarget_to_humanoid(motion, pos)
    assert humanoid.n_frames == 10 and "right_knee" in humanoid.skeleton.names
    metrics = retarget_metrics(motion, humanoid, pos)
    assert metrics["leg_joint_error_mean_m"] < 0.15  # measured 0.10 m (the labelled joints, not a BVH skeleton)


def test_labelling_needs_five_limbs():
    from pdbv.capture.model import capture_motion, human_joint_positions

    curves = [NonlinearSphericalShells().fit_transform(_points(TREE))] * 3
    motion, _, _ = capture_motion(curves, frame_rate=15.0)
    with pytest.raises(ValueError, match="4 limbs"):
        human_joint_positions(motion)


def test_a_limb_missing_from_some_frames_is_interpolated_there():
    from pdbv.capture.model import capture_motion

    bodies = _waving(frames=12)
    hidden = (5, 6)
    for t in hidden:  # the waving arm gone from these frames, as if it touched the trunk
        keep = [i for i in range(len(bodies[t].names)) if i not in (7, 8)]
        bodies[t] = CapsuleBody([bodies[t].names[i] for i in keep], bodies[t].starts[:, keep],
                                bodies[t].ends[:, keep], bodies[t].radii[keep], bodies[t].end_radii[keep])
    curves = [NonlinearSphericalShells().fit_transform(_points(b)) for b in bodies]
    assert [len(curves[t].leaves) for t in hidden] == [4, 4]
    motion, model, maps = capture_motion(curves, frame_rate=15.0, cutoff=0.0)
    missing = [m for m in range(len(model.parents)) if any(maps[t][m] is None for t in hidden)]
    assert missing and all(all(maps[t][m] is not None for t in (4, 7)) for m in missing)
    tips = motion.end_site_positions()
    hand = int(np.argmax(tips[0, :, 0]))  # the waving hand is the one farthest along +x
    before, after = tips[4, hand], tips[7, hand]
    sweep = after - before
    progress = [float((tips[t, hand] - before) @ sweep / (sweep @ sweep)) for t in hidden]
    # The joints move on straight lines (about the root) from the pose before to the pose
    # after; the tip, placed by the model's fixed link lengths, follows them in step, bowing
    # a little off the chord where the limb has several links (measured: 2-7 cm of a 70 cm sweep).
    assert 0.15 < progress[0] < progress[1] < 0.85, progress
    for t, f in zip(hidden, progress, strict=True):
        assert abs(f - (t - 4) / 3) < 0.12, progress
        assert np.linalg.norm(tips[t, hand] - (before + f * sweep)) < 0.12 * np.linalg.norm(sweep)


@needs_shared_data
def test_limbs_beside_each_other_are_split_where_the_volume_does_not_join_them():
    # A Bandai Namco punch whose fist passes close beside the other arm (frames 52-58 at
    # 30 fps): the two are near in the intrinsic space too, so the seed's clustering by
    # intrinsic proximity alone merges them; the volume's own adjacency keeps them apart.
    from pdbv.capture.body import capsule_body, limb_tips

    motion = load_bvh(SHARED_DATA / "bandai-namco-1" / "dataset-1_punch_normal_002.bvh").with_frames(slice(0, 60, 2))
    body = capsule_body(motion)
    grid = VoxelGrid.from_bounds(capture_volume_of(body), 128)
    tips = np.stack(list(limb_tips(motion).values()), axis=1)
    for frame in (26, 27, 28, 29):
        points = occupied_points(occupancy(body, grid, frame), grid)
        found = {}
        for split in (False, True):
            curve = NonlinearSphericalShells(split_disconnected=split).fit_transform(points)
            d = np.linalg.norm(curve.points[curve.leaves][:, None] - tips[frame][None], axis=-1)
            found[split] = len(curve.leaves) == 5 and bool(np.all(d.min(axis=0) < 0.12))
        assert found == {False: False, True: True}, (frame, found)
