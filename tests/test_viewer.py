"""`pdbv view` and :mod:`pdbv.workflows.viewer`: recordings read back with rerun's own reader."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, free_port, rerun_recording_summary, run_pdbv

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


@contextlib.contextmanager
def x_display():
    """A virtual X display (Debian's Xvfb, which `scripts/setup --dev` installs); yields its
    DISPLAY value. Xvfb picks a free display number and writes it to the pipe it is given."""
    xvfb = shutil.which("Xvfb")
    assert xvfb, "Xvfb is missing: scripts/setup --dev installs Debian's xvfb package"
    read, write = os.pipe()
    server = subprocess.Popen([xvfb, "-displayfd", str(write), "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                              pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    try:
        with os.fdopen(read) as numbers:
            display = numbers.readline().strip()
        assert display, "Xvfb did not start"
        yield f":{display}"
    finally:
        server.kill()
        server.wait()


@contextlib.contextmanager
def headless_viewer():
    """rerun-sdk's viewer with no window (it renders off screen, through Mesa's CPU Vulkan
    driver here) on a free port; yields its URL once it listens."""
    from pdbv.workflows.viewer import viewer_url

    port = free_port()
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    # The `rerun` script starts the viewer binary as a child: a group of its own ends both.
    viewer = subprocess.Popen([str(Path(sys.executable).parent / "rerun"), "--headless", "--port", str(port)],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_for_port(port, viewer)
        yield viewer_url(port)
    finally:
        os.killpg(viewer.pid, signal.SIGKILL)
        viewer.wait()


def wait_for_port(port: int, process=None, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while True:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        assert process is None or process.poll() is None, f"exited with status {process.returncode}"
        assert time.monotonic() < deadline, f"nothing listened on port {port} within {timeout} s"
        time.sleep(0.2)


def coloured_pixels(png: Path) -> int:
    """Pixels of a viewer screenshot's middle (inside its 3-D view, away from the panels and
    the top bar's coloured notices) with a saturated colour: the skeleton's, not the grey grid."""
    from PIL import Image

    rgb = np.asarray(Image.open(png).convert("RGB")).astype(int)
    h, w, _ = rgb.shape
    middle = rgb[int(0.2 * h):int(0.7 * h), int(0.2 * w):int(0.8 * w)]
    return int(((middle.max(axis=2) - middle.min(axis=2)) > 100).sum())


@pytest.fixture(scope="module")
def walk_catalog(tmp_path_factory):
    from pdbv.ingest.samples import sample_paths

    catalog = tmp_path_factory.mktemp("viewer") / "cat"
    run_pdbv("ingest", next(p for p in sample_paths() if p.stem == "131_01"), "-d", "walk", "--workers", "1",
             catalog=catalog)
    return catalog


def test_pdbv_view_sends_to_a_running_viewer_that_shows_the_skeleton(tmp_path, walk_catalog):
    import rerun as rr

    with headless_viewer() as url:
        viewer = rr.Viewer(url)
        viewer.save_screenshot(str(tmp_path / "before.png"))
        out = run_pdbv("view", "walk/131_01.motion", "--connect", url, catalog=walk_catalog, timeout=120)
        assert f"sent to the Rerun viewer at {url}" in out
        state = viewer.get_state()
        assert state.active_recording == "Recording:pdbv:walk/131_01.motion@1"
        [recording] = state.recordings
        [timeline] = recording.timelines  # `time` alone: the wall-clock timelines are off
        assert timeline.name == "time" and timeline.start == 0
        assert abs(timeline.end / 1e9 - (994 - 1) / 120) < 1e-6  # the walk's 994 frames at 120 fps, in ns
        viewer.save_screenshot(str(tmp_path / "after.png"))
    assert coloured_pixels(tmp_path / "before.png") == 0  # the welcome screen: nothing drawn
    assert coloured_pixels(tmp_path / "after.png") > 500  # the skeleton's joints and bones


def test_pdbv_view_with_a_display_opens_a_viewer_that_outlives_it_and_holds_no_pipe(walk_catalog):
    import rerun as rr

    from pdbv.workflows.viewer import viewer_url

    port = free_port()
    with x_display() as display:
        started = time.monotonic()
        # run_pdbv reads the output to its end: a viewer holding pdbv's stdout would stall it here.
        out = run_pdbv("view", "walk/131_01.motion", "--port", port, catalog=walk_catalog,
                       env={"DISPLAY": display, "WAYLAND_DISPLAY": ""}, timeout=120)
        assert time.monotonic() - started < 100
        assert f"sent to the Rerun viewer at {viewer_url(port)}" in out
        viewer = rr.Viewer(viewer_url(port))  # still running after pdbv exited
        assert viewer.get_state().active_recording == "Recording:pdbv:walk/131_01.motion@1"
        again = run_pdbv("view", "walk/131_01.motion", "--port", port, catalog=walk_catalog,
                         env={"DISPLAY": display, "WAYLAND_DISPLAY": ""}, timeout=120)
        assert f"sent to the Rerun viewer at {viewer_url(port)}" in again  # the open viewer is reused
        assert len(viewer.get_state().recordings) == 1  # one recording id: the second send replays it
    # The viewer started by pdbv has a session of its own; it ends with its display.


def test_pdbv_view_says_when_no_viewer_listens_or_the_url_is_not_one(walk_catalog):
    from pdbv.workflows.viewer import viewer_url

    nobody = viewer_url(free_port())
    assert f"no Rerun viewer is listening at {nobody}" in run_pdbv(
        "view", "walk/131_01.motion", "--connect", nobody, catalog=walk_catalog, check=False, with_stderr=True)
    assert "'http://example.org/' is not a Rerun viewer URL" in run_pdbv(
        "view", "walk/131_01.motion", "--connect", "http://example.org/", catalog=walk_catalog, check=False,
        with_stderr=True)
    assert "give one or the other" in run_pdbv("view", "walk/131_01.motion", "--connect", nobody, "-o", "x.rrd",
                                               catalog=walk_catalog, check=False, with_stderr=True)
