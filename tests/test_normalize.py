"""Normalization: Parquet motions, resampling, DOF presets, canonical names, features, DeepMimic, .seg."""

from __future__ import annotations

import io

import numpy as np
import pytest
from conftest import SHARED_DATA, needs_shared_data

from pdbv.ingest import (
    Motion,
    MotionError,
    NormalizeParams,
    SegFileError,
    Segment,
    body_frame_view,
    body_size,
    canonical_names,
    check_segments,
    deepmimic_clips,
    exponential_map,
    feature_view,
    format_seg,
    heading_angles,
    load_bvh,
    motion_to_table,
    normalize,
    parse_deepmimic,
    parse_seg,
    preset_joints,
    read_deepmimic,
    resample,
    select_joints,
    table_to_motion,
)
from pdbv.ingest.errors import DeepMimicError
from pdbv.ingest.samples import sample_paths


@pytest.fixture(scope="module")
def cmu():
    return load_bvh(sample_paths()[0])  # 131_01: CMU 31-joint, 120 fps


@pytest.fixture(scope="module")
def iclone():
    return load_bvh(sample_paths()[3])  # cmu_002_01: IClone CMU character, 60 fps


def test_parquet_motion_is_readable_without_pdbv(cmu, tmp_path):
    import duckdb
    import pandas as pd
    import pyarrow.parquet as pq

    path = tmp_path / "m.parquet"
    pq.write_table(motion_to_table(cmu), path)
    df = pd.read_parquet(path)
    assert len(df) == cmu.n_frames and {"frame", "time", "Hips.tx", "Hips.qw", "LeftKnee.qx"} <= set(df.columns)
    row = duckdb.sql(f"SELECT max(time) AS t, avg(\"Hips.ty\") AS y FROM '{path}'").fetchall()[0]
    assert row[0] == pytest.approx(cmu.duration) and 0.5 < row[1] < 1.2
    import json

    meta = json.loads(pq.read_schema(path).metadata[b"pdbv.motion"])
    assert meta["skeleton"]["names"][0] == "Hips" and meta["metadata"]["units"] == "cmu"
    assert meta["skeleton"]["channels"][1] == ["Zrotation", "Yrotation", "Xrotation"]
    back = table_to_motion(pq.read_table(path))
    np.testing.assert_array_equal(back.rotations, cmu.rotations)
    np.testing.assert_array_equal(back.translations, cmu.translations)


def test_resample_120_to_30_keeps_poses_at_shared_timestamps(cmu):
    low = resample(cmu, 30.0)
    assert low.frame_rate == 30.0 and low.n_frames == (cmu.n_frames - 1) // 4 + 1
    np.testing.assert_allclose(low.joint_positions(), cmu.joint_positions()[::4], atol=1e-12)
    assert "resampled 120 -> 30 fps" in low.metadata["steps"][-1]


def test_resample_to_a_non_divisor_rate_interpolates(iclone):
    up = resample(iclone, 100.0)
    src_t, new_t = iclone.times, up.times
    shared = [i for i, t in enumerate(new_t) if np.isclose(t * 60, round(t * 60))]
    assert len(shared) > 10
    for i in shared:
        j = int(round(new_t[i] * 60))
        dots = np.abs(np.sum(up.rotations[i] * iclone.rotations[j], axis=-1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-9)
    assert new_t[-1] <= src_t[-1] + 1e-12


def test_body_preset_drops_fingers_toes_and_dummy_joints_keeping_world_positions(iclone):
    names = preset_joints(iclone.skeleton, "body")
    assert "CC_Base_L_Index1" not in names and "CC_Base_L_ToeBase" not in names and "RL_BoneRoot" not in names
    body = select_joints(iclone, names)
    assert body.skeleton.n_joints == len(names) == 20  # 6 trunk/head, 4 per arm, 3 per leg
    before = iclone.joint_positions()
    after = body.joint_positions()
    for k, name in enumerate(body.skeleton.names):
        np.testing.assert_allclose(after[:, k], before[:, iclone.skeleton.index(name)], atol=1e-9)


def test_upper_body_and_global_motion_variants(cmu):
    upper = normalize(cmu, NormalizeParams(dofs="upper-body"))
    assert "LeftKnee" not in upper.skeleton.names and "LeftElbow" in upper.skeleton.names
    fixed = normalize(cmu, NormalizeParams(dofs="body", global_motion=False))
    assert np.ptp(fixed.translations[:, 0], axis=0).max() == 0
    full = feature_view(normalize(cmu, NormalizeParams(dofs="body")), include_root=True)
    local = feature_view(fixed, include_root=False)
    assert full.values.shape[1] == local.values.shape[1] + 6  # root rotation (3) + position (3): 48 vs 42 idea


@needs_shared_data
def test_canonical_names_unify_sources(cmu, iclone):
    bandai = load_bvh(SHARED_DATA / "bandai-namco-1" / "dataset-1_walk_normal_001.bvh")
    from pdbv.ingest import read_deepmimic

    dm = read_deepmimic(deepmimic_clips()["walk"])
    for motion, source_name in [(cmu, "LeftShoulder"), (iclone, "CC_Base_L_Upperarm"), (bandai, "UpperArm_L"),
                                (dm, "left_shoulder")]:
        canon = canonical_names(motion)
        k = canon.skeleton.index("left_shoulder")
        np.testing.assert_array_equal(canon.rotations[:, k], motion.rotations[:, motion.skeleton.index(source_name)])
    with pytest.raises(MotionError, match="known skeleton"):
        canonical_names(select_joints(load_bvh(sample_paths()[0]), ["Hips", "LHipJoint"]).__class__(
            motion.skeleton.renamed({n: f"x{i}" for i, n in enumerate(motion.skeleton.names)}),
            motion.rotations, motion.translations, motion.frame_rate))


def test_feature_view_has_no_wraparound_jumps():
    from scipy.spatial.transform import Rotation

    from pdbv.ingest import continuous_quaternions

    # A joint turning through +-180 degrees about z: Euler angles (and scipy's rotvec) jump,
    # the exponential map of the continuous quaternions does not (up to a full turn).
    angles = np.linspace(0, 1.9 * np.pi, 400)
    q = continuous_quaternions(Rotation.from_euler("z", angles[:, None]).as_quat())
    rv = exponential_map(q)
    assert np.abs(np.diff(rv, axis=0)).max() < 0.05
    np.testing.assert_allclose(np.linalg.norm(rv, axis=1), angles, atol=1e-9)
    euler = Rotation.from_quat(q).as_euler("zyx")
    assert np.abs(np.diff(euler[:, 0])).max() > 6
    assert np.abs(np.diff(Rotation.from_quat(q).as_rotvec(), axis=0)).max() > 6


def test_feature_view_end_effectors(cmu):
    view = feature_view(cmu)
    assert view.end_effector_names == ["left_wrist", "right_wrist", "left_ankle", "right_ankle", "head"]
    np.testing.assert_allclose(view.end_effectors[:, 0], cmu.joint_positions()[:, cmu.skeleton.index("LeftWrist")])
    assert view.values.shape == (cmu.n_frames, len(view.dof_names))


def test_deepmimic_clips_import_and_stand_at_plausible_height():
    clips = deepmimic_clips()
    assert {"walk", "run", "jump", "backflip"} <= set(clips)
    walk = read_deepmimic(clips["walk"])
    assert walk.skeleton.names[0] == "root" and walk.frame_rate == pytest.approx(30.0, rel=1e-3)
    pos = walk.joint_positions()
    feet = [walk.skeleton.index("left_ankle"), walk.skeleton.index("right_ankle")]
    assert 0.0 < pos[:, feet, 1].min() < 0.15
    assert 1.2 < pos[:, walk.skeleton.index("neck"), 1].max() < 1.6
    legs = np.linalg.norm(walk.skeleton.offsets[walk.skeleton.index("left_knee")])
    assert legs == pytest.approx(1.686184 * 0.25)


def test_deepmimic_bad_input():
    with pytest.raises(DeepMimicError, match="not JSON"):
        parse_deepmimic(b"{nope", "x.txt")
    with pytest.raises(DeepMimicError, match="expected 44 numbers"):
        parse_deepmimic(b'{"Frames": [[0.1, 1, 2]]}', "x.txt")
    with pytest.raises(DeepMimicError, match="Frames"):
        parse_deepmimic(b'{"Loop": "wrap"}', "x.txt")


def test_seg_round_trip_and_errors():
    text = "# comment\n0 120 reach\n\n120 245   # trailing comment\n245\t400 wave hello\n"
    segs = parse_seg(text, "a.seg")
    assert segs == [Segment(0, 120, "reach"), Segment(120, 245), Segment(245, 400, "wave hello")]
    assert parse_seg(format_seg(segs)) == segs
    for bad, line, words in [("0 10\n5 20\n", 2, "overlaps"), ("10 5\n", 1, "start < end"),
                             ("a b\n", 1, "integers"), ("7\n", 1, "start end"), ("# only\n", None, "no intervals")]:
        with pytest.raises(SegFileError, match=words) as info:
            parse_seg(bad, "b.seg")
        assert info.value.line == line
    with pytest.raises(SegFileError, match="past"):
        check_segments(segs, 300)


def test_manifest_labels(tmp_path):
    from pdbv.ingest import labels_for, read_manifest

    (tmp_path / "m.tsv").write_text("path\tlabel\tframes\nsub/a.bvh\twalk\t10\n")
    manifest = read_manifest(tmp_path / "m.tsv")
    assert labels_for(manifest, tmp_path / "sub" / "a.bvh") == {"label": "walk", "frames": 10}
    assert labels_for(manifest, "/elsewhere/a.bvh") == {"label": "walk", "frames": 10}
    assert labels_for(manifest, "b.bvh") == {}


def test_motion_validation():
    from pdbv.ingest import Motion, Skeleton

    sk = Skeleton(("a",), np.array([-1]), np.zeros((1, 3)), ((),))
    with pytest.raises(MotionError):
        Motion(sk, np.zeros((3, 2, 4)), np.zeros((3, 2, 3)), 30.0)
    with pytest.raises(MotionError):
        Motion(sk, np.zeros((3, 1, 4)), np.zeros((3, 1, 3)), 0.0)
    with pytest.raises(MotionError):
        Skeleton(("a", "b"), np.array([-1, 1]), np.zeros((2, 3)), ((), ()))
    buf = io.BytesIO()
    assert buf.getvalue() == b""


def test_fast_quaternion_paths_match_scipy():
    from scipy.spatial.transform import Rotation

    from pdbv.ingest import quaternion, read_bvh

    for path in sample_paths():
        bvh = read_bvh(path)
        m = load_bvh(path)
        col = 0
        for k, joint in enumerate(bvh.joints):
            cols = [col + i for i, c in enumerate(joint.channels) if c.endswith("rotation")]
            col += len(joint.channels)
            if cols:
                ref = Rotation.from_euler(m.skeleton.rotation_order(k), bvh.values[:, cols], degrees=True).as_quat()
                np.testing.assert_allclose(np.abs(np.sum(ref * m.rotations[:, k], axis=1)), 1.0, atol=1e-12)
        # FK with scipy matrices, the slow obvious way, for reference.
        mats = Rotation.from_quat(m.rotations.reshape(-1, 4)).as_matrix().reshape(m.n_frames, -1, 3, 3)
        world_r = np.empty_like(mats)
        world_p = np.empty(m.translations.shape)
        for k, p in enumerate(m.skeleton.parents):
            if p < 0:
                world_r[:, k], world_p[:, k] = mats[:, k], m.translations[:, k]
            else:
                world_r[:, k] = world_r[:, p] @ mats[:, k]
                world_p[:, k] = world_p[:, p] + np.einsum("fab,fb->fa", world_r[:, p], m.translations[:, k])
        rot, pos = m.world_transforms()
        np.testing.assert_allclose(pos, world_p, atol=1e-9)
        np.testing.assert_allclose(rot, world_r, atol=1e-9)
    q = Rotation.random(50, random_state=3).as_quat()
    v = np.random.default_rng(3).normal(size=(50, 3))
    np.testing.assert_allclose(quaternion.rotate(q, v), Rotation.from_quat(q).apply(v), atol=1e-12)
    np.testing.assert_allclose(quaternion.to_matrix(q), Rotation.from_quat(q).as_matrix(), atol=1e-12)


def test_deepmimic_motion_exports_to_bvh_and_back():
    from pdbv.ingest import bvh_to_motion, format_bvh, motion_to_bvh, parse_bvh

    walk = read_deepmimic(deepmimic_clips()["walk"])
    again = bvh_to_motion(parse_bvh(format_bvh(motion_to_bvh(walk), precision=None)), units="m")
    np.testing.assert_allclose(again.joint_positions(), walk.joint_positions(), atol=1e-9)


def _turned_and_moved(motion, angle: float, shift) -> Motion:
    """The same performance with the room turned by ``angle`` about the up (y) axis and moved."""
    from scipy.spatial.transform import Rotation

    turn = Rotation.from_euler("y", angle)
    rotations, translations = motion.rotations.copy(), motion.translations.copy()
    for k in np.flatnonzero(motion.skeleton.parents == -1):
        rotations[:, k] = (turn * Rotation.from_quat(rotations[:, k])).as_quat()
        translations[:, k] = turn.apply(translations[:, k]) + shift
    return Motion(motion.skeleton, rotations, translations, motion.frame_rate, dict(motion.metadata))


def test_body_frame_view_does_not_see_where_the_room_points(cmu):
    base = body_frame_view(cmu)
    moved = body_frame_view(_turned_and_moved(cmu, 2.1, [3.0, 0.0, -5.0]))
    assert base.dof_names == moved.dof_names and base.dof_names[-3:] == ["Hips.vx", "Hips.vy", "Hips.vz"]
    assert not any(n.startswith("Hips.p") for n in base.dof_names)  # the pelvis is the origin
    np.testing.assert_allclose(moved.values, base.values, atol=1e-9)
    # while the joint angles of the root do change with the room
    assert np.abs(feature_view(_turned_and_moved(cmu, 2.1, [0, 0, 0])).values - feature_view(cmu).values).max() > 0.5
    theta = heading_angles(cmu)
    assert theta.shape == (cmu.n_frames,)
    turned = heading_angles(_turned_and_moved(cmu, 0.5, [0, 0, 0]))
    np.testing.assert_allclose(np.angle(np.exp(1j * (turned - theta))), 0.5, atol=1e-9)


def test_body_frame_view_tells_forwards_from_backwards(cmu):
    # 131_01 walks: the travel in the body's frame reverses when the clip plays backwards
    forward = body_frame_view(cmu, per_body_size=False)
    backward = body_frame_view(cmu.with_frames(slice(None, None, -1)), per_body_size=False)
    v = forward.values[:, -3:]
    assert np.linalg.norm(v.mean(axis=0)) > 0.3  # about a metre per second over 1 s
    np.testing.assert_allclose(backward.values[::-1, -3:], -v, atol=1e-9)
    still = body_frame_view(cmu, velocity_time=0.0, per_body_size=False)
    assert still.values.shape[1] == forward.values.shape[1] - 3
    np.testing.assert_allclose(still.values, forward.values[:, :-3])
    with pytest.raises(MotionError, match="velocity_time"):
        body_frame_view(cmu, velocity_time=-1.0)


def test_body_frame_view_of_an_unknown_skeleton_takes_the_heading_from_the_root(cmu):
    # no known family: no hips or shoulders by name, so the root's own axis gives the heading
    names = {n: f"j{k}" for k, n in enumerate(cmu.skeleton.names)}
    unknown = Motion(cmu.skeleton.renamed(names), cmu.rotations, cmu.translations, cmu.frame_rate, {})
    base = body_frame_view(unknown)
    assert base.dof_names[-3:] == ["j0.vx", "j0.vy", "j0.vz"] and "j0.px" not in base.dof_names
    moved = body_frame_view(_turned_and_moved(unknown, -1.3, [1.0, 0.0, 2.0]))
    np.testing.assert_allclose(moved.values, base.values, atol=1e-9)


def test_body_frame_view_compares_bodies_of_any_size(cmu):
    # the same performance by a body 0.6 times the size gives the same features
    small = Motion(cmu.skeleton.scaled(0.6), cmu.rotations, cmu.translations * 0.6, cmu.frame_rate,
                   dict(cmu.metadata))
    assert body_size(small) == pytest.approx(0.6 * body_size(cmu))
    assert 1.2 < body_size(cmu) < 2.0  # pelvis to head plus a leg: about a standing height, metres
    np.testing.assert_allclose(body_frame_view(small).values, body_frame_view(cmu).values, atol=1e-9)
    metres = body_frame_view(cmu, per_body_size=False).values
    np.testing.assert_allclose(metres / body_size(cmu), body_frame_view(cmu).values, atol=1e-12)
