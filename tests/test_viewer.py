"""`pdbv view` and :mod:`pdbv.workflows.viewer`: recordings read back with rerun's own reader."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import REPO, rerun_recording_summary, run_pdbv

pytest.importorskip("rerun")


@pytest.fixture(scope="module")
def walk():
    """The first 15 frames of the bundled CMU walk, at 30 fps."""
    from pdbv.ingest import load_bvh, resample

    motion = load_bvh(REPO / "ingest" / "samples" / "cmu" / "131_01.bvh")
    return resample(motion, 30.0).with_frames(slice(0, 15))


def test_a_motion_and_its_humanoid_rollout_play_on_one_timeline(cat, tmp_path, walk):
    from pdbv.ingest import motion_to_table
    from pdbv.synthesize.humanoid import rollout_table, track
    from pdbv.synthesize.retarget import retarget_to_humanoid
    from pdbv.workflows.viewer import record_artifacts

    cat.put_table("walk", "131_01.motion", motion_to_table(walk), kind="motion")
    rollout = track(retarget_to_humanoid(walk))
    cat.put_table("walk", "131_01.rollout", rollout_table(rollout), kind="rollout")
    logged = record_artifacts(cat, ["walk/131_01.motion", "walk/131_01.rollout"], output=tmp_path / "walk.rrd")
    assert {item["frames"] for item in logged.values()} == {15}
    summary = rerun_recording_summary(tmp_path / "walk.rrd")
    times = np.arange(15) / 30.0
    for entity in ("/world/walk/131_01.motion/joints", "/world/walk/131_01.motion/bones",
                   "/world/walk/131_01.rollout/links", "/world/walk/131_01.rollout/bones"):
        np.testing.assert_allclose(sorted(summary[entity]["times"]), times, atol=1e-6)
        assert summary[entity]["timelines"] == {"time"}  # no wall-clock timelines beside it
    assert summary["/world"]["rows"] == 1  # the world's up axis, static


def test_the_humanoid_link_tree_is_the_urdf_s():
    from pdbv.synthesize.humanoid import LINK_PARENTS, Humanoid

    with Humanoid() as h:
        by_index = {j: name for name, j in h.joints.items()}
        parents = {name: by_index.get(h.pb.getJointInfo(h.body, j, physicsClientId=h.client)[16], "root")
                   for name, j in h.joints.items() if name != "root"}
    assert parents == LINK_PARENTS


def test_pdbv_view_writes_a_recording_and_refuses_what_it_cannot_show(tmp_path):
    from pdbv.catalog import Catalog
    from pdbv.ingest.samples import sample_paths

    catalog = tmp_path / "cat"
    run_pdbv("ingest", next(p for p in sample_paths() if p.stem == "131_01"), "-d", "walk", "--workers", "1",
             catalog=catalog)
    with Catalog(catalog) as cat:
        cat.put_bytes("walk", "picture", b"\x89PNG\r\n\x1a\n", kind="report")
    headless = {"DISPLAY": "", "WAYLAND_DISPLAY": ""}
    out = run_pdbv("view", "walk/131_01.motion", "--json", cwd=tmp_path, catalog=catalog, env=headless)
    [item] = json.loads(out)
    assert item["path"] == "world/walk/131_01.motion" and item["frames"] > 100
    recording = tmp_path / "walk-131_01.motion.rrd"  # without a display: written where the user is
    summary = rerun_recording_summary(recording)
    assert len(summary["/world/walk/131_01.motion/joints"]["times"]) == item["frames"]
    again = run_pdbv("view", "walk/131_01.motion", cwd=tmp_path, catalog=catalog, env=headless, check=False,
                     with_stderr=True)
    assert "exists (--force replaces it)" in again
    refused = run_pdbv("view", "walk/picture", "-o", tmp_path / "p.rrd", catalog=catalog, check=False, with_stderr=True)
    assert "walk/picture@1 is a report; pdbv view shows motion" in refused and not (tmp_path / "p.rrd").exists()
