"""Imitation by the pybullet humanoid (DIRECT mode only): replay, pinned PD tracking, falls."""

from __future__ import annotations

import numpy as np
import pytest

from pdbv.ingest import deepmimic_clips, load_bvh, read_deepmimic
from pdbv.ingest.samples import sample_paths
from pdbv.synthesize.errors import SynthesizeError
from pdbv.synthesize.humanoid import TrackingParams, track


@pytest.fixture(scope="module")
def walk():
    return read_deepmimic(deepmimic_clips()["walk"])


def test_replay_reproduces_the_reference_exactly(walk):
    r = track(walk, TrackingParams(mode="replay"))
    assert r.metrics["max_joint_error_rad"] < 1e-6
    # pybullet's link frames are where our forward kinematics puts the joints.
    assert np.abs(r.link_positions - r.reference_positions).max() < 1e-6


@pytest.mark.parametrize("clip, joint_bound, ee_bound", [("walk", 0.03, 0.025), ("punch", 0.045, 0.045)])
def test_pinned_stable_pd_tracks_deepmimic_clips(clip, joint_bound, ee_bound):
    motion = read_deepmimic(deepmimic_clips()[clip])
    m = track(motion, TrackingParams(mode="pinned")).metrics
    # Measured: walk 0.022 rad and 1.9 cm, punch 0.038 rad and 3.8 cm mean errors.
    assert m["mean_joint_error_rad"] < joint_bound and m["mean_end_effector_error_m"] < ee_bound
    assert m["root_error_m"] < 0.03 and m["time_to_fall_s"] is None


def test_damping_ratio_is_what_pybullets_stable_pd_needs(walk):
    # DeepMimic's kd = kp / 10 in pybullet's STABLE_PD_CONTROL leaves the joints lagging.
    deepmimic = track(walk, TrackingParams(mode="pinned", kd_ratio=0.1)).metrics
    default = track(walk, TrackingParams(mode="pinned")).metrics
    assert default["mean_joint_error_rad"] < 0.75 * deepmimic["mean_joint_error_rad"]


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


def test_loading_the_humanoid_prints_nothing_on_stdout(capfd):
    """pybullet's URDF importer writes 16 lines of b3Warning to file descriptor 1 for the
    humanoid's spherical joints; they must not mix with a command's output."""
    from pdbv.synthesize.humanoid import Humanoid

    capfd.readouterr()
    sim = Humanoid()
    try:
        assert len(sim.joints) == 15
    finally:
        sim.close()
    out, _ = capfd.readouterr()
    assert "b3Warning" not in out and "urdfdom" not in out
    print("still here")  # stdout itself is restored
    assert capfd.readouterr().out == "still here\n"


def test_imitate_cli_stores_rollout_motion_mcap_and_filmstrip(tmp_path):
    import io
    import json

    from conftest import run_pdbv
    from mcap.reader import make_reader

    from pdbv.catalog import Catalog
    from pdbv.ingest import read_bvh

    def run(*args):
        return run_pdbv(*args, catalog=tmp_path / "cat")

    run("ingest", deepmimic_clips()["walk"], "-d", "clips", "--workers", "1")
    out = run("imitate", "clips/humanoid3d_walk.motion", "--mode", "pinned", "--filmstrip", "3", "--workers", "1")
    assert "pinned: mean joint error" in out
    cat = Catalog(tmp_path / "cat")
    rollout = cat.get("clips/humanoid3d_walk.imitate-pinned.rollout")
    assert rollout.metadata["mean_joint_error_rad"] < 0.05
    assert [p.ref for p, _ in cat.parents(rollout)] == ["clips/humanoid3d_walk.motion@1"]
    table = cat.read_table(rollout)
    assert table.num_rows == 39 and "left_wrist.px" in table.column_names
    reader = make_reader(io.BytesIO(cat.get_bytes("clips/humanoid3d_walk.imitate-pinned.mcap")))
    schemas = {s.name for s in reader.get_summary().schemas.values()}
    assert schemas == {"foxglove.FrameTransform"} and reader.get_summary().statistics.message_count == 39 * 15 + 1
    # Z-up for Foxglove: world -> simulation turns the humanoid's +y (up) into +z.
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from scipy.spatial.transform import Rotation

    reader = make_reader(io.BytesIO(cat.get_bytes("clips/humanoid3d_walk.imitate-pinned.mcap")))
    transforms = [FrameTransform.FromString(m.data) for _, _, m in reader.iter_messages(topics=["/tf"])]
    [root] = [t for t in transforms if t.child_frame_id == "simulation"]
    assert root.parent_frame_id == "world"
    r = root.rotation
    assert np.allclose(Rotation.from_quat([r.x, r.y, r.z, r.w]).apply([0, 1, 0]), [0, 0, 1])
    links = [t for t in transforms if t.child_frame_id != "simulation"]
    assert len(links) == 39 * 15 and {t.parent_frame_id for t in links} == {"simulation"}
    up = Rotation.from_quat([r.x, r.y, r.z, r.w])
    neck, root_link = ([t for t in links if t.child_frame_id == name][0].translation for name in ("neck", "root"))
    # Upright in world: the neck above the pelvis along +z.
    assert up.apply([neck.x, neck.y, neck.z])[2] - up.apply([root_link.x, root_link.y, root_link.z])[2] > 0.2
    assert cat.get_bytes("clips/humanoid3d_walk.imitate-pinned.filmstrip")[:4] == b"\x89PNG"
    run("export", "bvh", "clips/humanoid3d_walk.imitate-pinned.tracked", "-o", str(tmp_path / "tracked.bvh"))
    assert read_bvh(tmp_path / "tracked.bvh").n_frames == 39
    assert json.loads(run("catalog", "query", "SELECT count(*) AS n FROM rollout", "--json"))[0]["n"] == 39


@pytest.mark.parametrize("source", ["cmu", "iclone", "bandai"])
def test_retargeting_keeps_leg_joints_and_grounds_the_feet(source):
    from conftest import SHARED_DATA

    from pdbv.synthesize.retarget import retarget_metrics, retarget_to_humanoid

    if source == "bandai":
        path = SHARED_DATA / "bandai-namco-1" / "dataset-1_walk_normal_001.bvh"
        if not path.exists():
            pytest.skip(f"real motion data not found at {SHARED_DATA}")
        motion = load_bvh(path)
    else:
        motion = load_bvh(sample_paths()[0 if source == "cmu" else 3])
    humanoid = retarget_to_humanoid(motion)
    m = retarget_metrics(motion, humanoid)
    # Measured: leg joints 0.9-2.0 cm (mean), <= 2.6 cm (max) from the scaled source.
    assert m["leg_joint_error_mean_m"] < 0.03 and m["leg_joint_error_max_m"] < 0.05, m
    assert abs(m["foot_height_p5_m"] - 0.053) < 1e-6 and m["foot_height_p50_m"] < 0.15
    tracked = track(humanoid, TrackingParams(mode="pinned")).metrics
    assert tracked["mean_joint_error_rad"] < 0.25 and np.isfinite(tracked["mean_end_effector_error_m"])


def test_retargeting_the_humanoid_to_itself_changes_nothing(walk):
    from pdbv.synthesize.retarget import retarget_metrics, retarget_to_humanoid

    again = retarget_to_humanoid(walk)
    m = retarget_metrics(walk, again)
    assert m["leg_joint_error_max_m"] < 1e-6 and m["arm_joint_error_max_m"] < 1e-6


def test_the_rendered_humanoid_shows_its_sides_in_colour_on_a_plain_floor():
    """The filmstrip's frames: left limbs red, right limbs blue, against a floor with no
    checker texture (grey on grey before)."""
    from pdbv.synthesize.humanoid import Humanoid

    with Humanoid() as h:
        img = h.render([0.0, 0.9, 0.0]).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    red = (r > g + 60) & (r > b + 60)
    blue = (b > r + 30) & (b > g)
    # At rest the body is seen side-on, its right side mostly behind its left; both show.
    assert red.sum() > 1000 and blue.sum() > 100
    # The floor's lower rows are one flat colour, not squares of two.
    floor = img[-20:].reshape(-1, 3)
    assert floor.std(axis=0).max() < 12
