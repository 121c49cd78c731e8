"""Capture sessions with hostile header and metadata fields: typed errors only (issue
"Integrity" item 6). The campaign itself is tests/mcap_fuzz.py; CI runs a slice of it."""

from __future__ import annotations

import json

import pytest
from mcap_fuzz import base_case, build, fuzz

from pdbv.ingest import SessionCorruptError, SessionError, read_session


def test_a_slice_of_the_fuzz_campaign_raises_only_typed_errors():
    counts = fuzz(cases=1500, seed=11)
    assert counts["untyped"] == 0, counts["failures"]
    assert counts["hangs"] == 0
    assert counts["error"] > 500 and counts["ok"] > 100  # both outcomes occur: the cases bite


def test_the_base_case_is_a_valid_session():
    session = read_session(build(base_case()), "base.mcap")
    assert session.n_frames == 3 and session.check_images() == 3 * 2 + 2 * 2
    json.dumps(session.summary(), allow_nan=False)


@pytest.mark.parametrize("key,value", [("frame_rate", "nan"), ("frame_rate", "1e-320"), ("frame_rate", "inf"),
                                       ("frame_rate", "-30"), ("capture_volume", "[[0,0,0],[1,1]]"),
                                       ("capture_volume", "{"), ("capture_volume", "[[1,1,1],[0,0,0]]"),
                                       ("background_until_ns", "1e5"), ("background_until_ns", str(2 ** 64))])
def test_hostile_metadata_fields_are_refused_on_read(key, value):
    case = base_case()
    case["metadata"][key] = value
    with pytest.raises(SessionCorruptError, match=key):
        read_session(build(case), "hostile.mcap")


def test_a_log_time_past_int64_is_refused():
    case = base_case()
    case["images"]["c0"][2] = (2 ** 63, *case["images"]["c0"][2][1:])
    with pytest.raises(SessionCorruptError, match="2\\^63"):
        read_session(build(case), "late.mcap")


@pytest.mark.parametrize("value", [float("nan"), float("inf"), 1e308])
def test_a_camera_translation_that_is_not_a_place_is_refused(value):
    case = base_case()
    case["cameras"]["c1"]["translation"][0] = value
    with pytest.raises(SessionCorruptError, match="translation"):
        read_session(build(case), "pose.mcap")


def test_images_whose_pixels_do_not_decode_are_found_by_check_images():
    case = base_case()
    log_time, fmt, data = case["images"]["c0"][1]  # camera c0 records PNG
    broken = data[:40] + bytes(len(data) - 40)  # a valid header, zeroed pixel data
    case["images"]["c0"][1] = (log_time, fmt, broken)
    session = read_session(build(case), "pixels.mcap")  # the header is fine
    with pytest.raises(SessionError, match="does not decode"):
        session.check_images()
