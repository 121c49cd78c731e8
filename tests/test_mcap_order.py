"""Every MCAP pdbv writes is in log-time order with chunk compression chosen per content, and
sessions recorded in any order are read (issue "mcap doctor")."""

from __future__ import annotations

import dataclasses
import io
import random

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_fuzz import base_case, build

from pdbv.capture.synthetic import SyntheticRig, render_session
from pdbv.ingest import Camera, SessionError, load_bvh, read_session, resample, write_session
from pdbv.ingest.samples import sample_paths

RIG = SyntheticRig(n_cameras=3, width=64, height=48, background_frames=4)


def log_times_in_file_order(data: bytes) -> list[int]:
    reader = make_reader(io.BytesIO(data))
    return [message.log_time for _, _, message in reader.iter_messages(log_time_order=False)]


def chunk_compressions(data: bytes) -> set[str]:
    summary = make_reader(io.BytesIO(data)).get_summary()
    return {c.compression for c in summary.chunk_indexes}


@pytest.mark.parametrize("image_format, compression", [("jpeg", ""), ("png", ""), ("raw", "zstd")])
def test_synthetic_sessions_are_in_log_time_order_and_compressed_per_content(image_format, compression):
    motion = load_bvh(next(p for p in sample_paths() if p.stem == "131_01")).with_frames(slice(0, 32))
    motion = resample(motion, motion.frame_rate / 8).with_frames(slice(0, 4))
    data = render_session(motion, dataclasses.replace(RIG, image_format=image_format)).mcap
    times = log_times_in_file_order(data)
    assert len(times) == 3 * (4 + 4) + 2 * 3 and times == sorted(times)
    assert chunk_compressions(data) == {compression}


def test_a_packed_session_whose_frames_start_at_zero_is_in_order():
    cams = [Camera(f"c{i}", 8, 6, [5, 0, 4, 0, 5, 3, 0, 0, 1], rig_from_camera=np.eye(4)) for i in range(2)]
    img = np.zeros((6, 8, 3), np.uint8)
    frames = [(k * 33_333_333, {c.name: img for c in cams}) for k in range(3)]
    data = write_session(cams, frames, {c.name: [img] * 5 for c in cams}, {"frame_rate": "30", "units": "m"},
                         image_format="png")
    times = log_times_in_file_order(data)
    assert times == sorted(times)
    with pytest.raises(SessionError, match="must not decrease"):
        write_session(cams, frames[::-1], {c.name: [img] for c in cams}, {"frame_rate": "30"}, image_format="png")


def test_the_rollout_mcap_is_in_log_time_order():
    from pdbv.ingest import deepmimic_clips, read_deepmimic
    from pdbv.synthesize.humanoid import TrackingParams, rollout_mcap, track

    walk = read_deepmimic(deepmimic_clips()["walk"])
    rollout = track(walk, TrackingParams(mode="replay"))
    data = rollout_mcap(rollout)
    times = log_times_in_file_order(data)
    assert len(times) > 100 and times == sorted(times)


def test_a_session_recorded_out_of_order_reads_as_the_ordered_one():
    case = base_case()
    ordered = read_session(build(case), "ordered.mcap")
    shuffled_bytes = build(case, shuffle=random.Random(5))
    times = log_times_in_file_order(shuffled_bytes)
    assert times != sorted(times)  # it really is out of order
    shuffled = read_session(shuffled_bytes, "shuffled.mcap")
    assert np.array_equal(shuffled.frame_times, ordered.frame_times)
    for k in range(ordered.n_frames):
        for cam in ordered.cameras:
            assert np.array_equal(shuffled.image(k, cam), ordered.image(k, cam))
    assert shuffled.check_images() == ordered.check_images()
