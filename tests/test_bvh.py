"""BVH reading and writing on real files and on every kind of malformed input."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SHARED_DATA, needs_shared_data, shared_bvh_files

from pdbv.ingest import (
    BvhDataError,
    BvhSyntaxError,
    IngestError,
    NotTextError,
    UnsupportedError,
    bvh_to_motion,
    format_bvh,
    load_bvh,
    motion_to_bvh,
    parse_bvh,
    read_bvh,
    snap_frame_rate,
)
from pdbv.ingest.samples import sample_paths

SIMPLE = b"""HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT Spine
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.0333333
1 2 3 0 0 0 0 0 0
4 5 6 10 20 30 40 50 60
"""


def _round_trip(bvh, precision=6):
    again = parse_bvh(format_bvh(bvh, precision), "rt")
    assert [(j.name, j.parent, j.channels) for j in again.joints] == [(j.name, j.parent, j.channels) for j in bvh.joints]
    for a, b in zip(again.joints, bvh.joints, strict=True):
        np.testing.assert_allclose(a.offset, b.offset, atol=0.5 * 10**-precision * 1.0001)
    assert len(again.end_sites) == len(bvh.end_sites)
    np.testing.assert_allclose(again.values, bvh.values, rtol=0, atol=0.5 * 10**-precision * 1.0001)
    assert again.frame_rate == bvh.frame_rate
    return again


def test_bundled_samples_parse_and_round_trip():
    paths = sample_paths()
    assert len(paths) == 7
    for path in paths:
        bvh = read_bvh(path)
        assert bvh.n_frames > 100 and bvh.frame_rate in (60.0, 120.0)
        _round_trip(bvh)


@needs_shared_data
@pytest.mark.parametrize("path", shared_bvh_files(), ids=lambda p: p.name)
def test_every_shared_file_parses_and_round_trips(path):
    bvh = read_bvh(path)
    assert bvh.values.shape == (bvh.n_frames, bvh.n_channels)
    _round_trip(bvh)


@needs_shared_data
def test_manifest_frame_counts_and_rates_match():
    import csv

    with open(SHARED_DATA / "MANIFEST.tsv") as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    assert len(rows) == 181
    for row in rows[::9]:
        bvh = read_bvh(SHARED_DATA / row["path"])
        assert bvh.n_frames == int(row["frames"]) and bvh.frame_rate == float(row["fps"])
        assert len(bvh.joints) == int(row["joints"])


def test_lossless_writer_precision():
    bvh = parse_bvh(SIMPLE)
    bvh.values = bvh.values + 1e-9 * np.arange(bvh.values.size).reshape(bvh.values.shape)
    again = parse_bvh(format_bvh(bvh, precision=None))
    np.testing.assert_array_equal(again.values, bvh.values)


def test_fk_bone_lengths_equal_offsets():
    for path in sample_paths()[:4]:
        m = load_bvh(path)
        pos = m.joint_positions()
        sk = m.skeleton
        for j in range(1, sk.n_joints):
            if sk.has_position_channels()[j]:
                continue
            lengths = np.linalg.norm(pos[:, j] - pos[:, sk.parents[j]], axis=1)
            np.testing.assert_allclose(lengths, np.linalg.norm(sk.offsets[j]), atol=1e-9)


@needs_shared_data
def test_bandai_namco_feet_near_ground_when_standing():
    m = load_bvh(SHARED_DATA / "bandai-namco-1" / "dataset-1_bow_normal_001.bvh")
    assert m.metadata["units"] == "cm" and m.metadata["skeleton_family"] == "bandai-namco-22"
    pos = m.joint_positions()
    feet = [m.skeleton.index(n) for n in ("Toes_L", "Toes_R", "Foot_L", "Foot_R")]
    first = pos[0, feet, 1]  # Y up
    assert np.all(first < 0.15) and np.all(first > -0.05), first
    head = pos[0, m.skeleton.index("Head"), 1]
    assert 1.3 < head < 1.9, head


def test_cmu_units_give_human_size():
    m = load_bvh(sample_paths()[0])
    assert m.metadata["units"] == "cmu"
    pos = m.joint_positions()
    height = pos[0, m.skeleton.index("Head"), 1] - pos[0, :, 1].min()
    assert 1.2 < height < 1.9, height


def test_frame_time_snapping():
    assert snap_frame_rate(".0083333") == (120.0, True)
    assert snap_frame_rate("0.033333") == (30.0, True)
    assert snap_frame_rate("0.016667") == (60.0, True)
    assert snap_frame_rate("0.0333667") == (29.97, True)
    assert snap_frame_rate("0.01") == (100.0, False)
    rate, snapped = snap_frame_rate("0.0123456789")
    assert not snapped and rate == pytest.approx(1 / 0.0123456789)


def test_motion_round_trip_through_bvh_preserves_rotations():
    m = load_bvh(sample_paths()[1])
    again = bvh_to_motion(parse_bvh(format_bvh(motion_to_bvh(m), precision=None)), units="cmu")
    np.testing.assert_allclose(again.joint_positions(), m.joint_positions(), atol=1e-9)
    dots = np.abs(np.sum(again.rotations * m.rotations, axis=-1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)


def test_quaternions_are_unit_and_hemisphere_continuous():
    m = load_bvh(sample_paths()[4])
    np.testing.assert_allclose(np.linalg.norm(m.rotations, axis=-1), 1.0, atol=1e-12)
    assert np.all(np.sum(m.rotations[1:] * m.rotations[:-1], axis=-1) >= 0)


def test_names_with_spaces_colons_dots_and_per_joint_orders_and_crlf():
    text = (b"HIERARCHY\r\nROOT mixamorig:Hips\r\n{\r\n  OFFSET 0 0 0\r\n  CHANNELS 6 Xposition Yposition Zposition "
            b"Xrotation Yrotation Zrotation \r\n  JOINT Bip01 L.Thigh {\r\n    OFFSET 1 -2 0\r\n    CHANNELS 3 "
            b"Yrotation Zrotation Xrotation\r\n    End Site\r\n    {\r\n      OFFSET 0 -3 0\r\n    }\r\n  }\r\n}\r\n"
            b"MOTION\r\nFrames:\t2\r\nFrame Time:\t0.1\r\n0\t0  0 10 20 30 1 2 3 \r\n1 1 1 0 0 0 0 0 0\r\n\r\n")
    bvh = parse_bvh(text, "mixed.bvh")
    assert [j.name for j in bvh.joints] == ["mixamorig:Hips", "Bip01 L.Thigh"]
    assert bvh.joints[1].channels == ("Yrotation", "Zrotation", "Xrotation")
    assert bvh.values.shape == (2, 9) and bvh.values[0, 3:6].tolist() == [10, 20, 30]
    m = bvh_to_motion(bvh, units="m")
    from scipy.spatial.transform import Rotation

    expected = Rotation.from_euler("XYZ", [10, 20, 30], degrees=True).as_quat()
    assert abs(abs(np.dot(m.rotations[0, 0], expected)) - 1) < 1e-12


def test_several_roots_are_supported():
    text = (b"HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n}\n"
            b"ROOT B\n{\nOFFSET 1 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n}\n"
            b"MOTION\nFrames: 1\nFrame Time: 0.5\n1 2 3 4 5 6 0 90 0\n")
    bvh = parse_bvh(text)
    assert [j.parent for j in bvh.joints] == [-1, -1]
    m = bvh_to_motion(bvh, units="m")
    np.testing.assert_allclose(m.joint_positions()[0], [[1, 2, 3], [4, 5, 6]])
    _round_trip(bvh)


BAD_CASES = {
    "empty": (b"", BvhSyntaxError, 1, "empty file"),
    "whitespace": (b"  \n\n", BvhSyntaxError, 1, "empty file"),
    "binary": (b"\x89PNG\r\n\x1a\n\x00\x00\x00IHDR" + bytes(range(256)), NotTextError, None, "binary"),
    "no hierarchy keyword": (b"ROOT x\n{\n}\n", BvhSyntaxError, 1, "HIERARCHY"),
    "truncated in hierarchy": (SIMPLE[:SIMPLE.index(b"\t\tOFFSET 0 10")], BvhSyntaxError, 7, "unclosed"),
    "truncated mid line": (SIMPLE[:60], BvhSyntaxError, 5, "CHANNELS says 6 but names 2"),
    "missing brace": (SIMPLE.replace(b"\t\t}\n\t}\n}", b"\t\t}\n\t}"), BvhSyntaxError, 14, "missing '}'"),
    "extra brace": (SIMPLE.replace(b"}\nMOTION", b"}\n}\nMOTION"), BvhSyntaxError, 16, "unmatched '}'"),
    "channel count mismatch": (SIMPLE.replace(b"CHANNELS 3 Z", b"CHANNELS 4 Z"), BvhSyntaxError, 9, "CHANNELS says 4"),
    "unknown channel": (SIMPLE.replace(b"Xrotation Yrotation\n\t\tEnd", b"Xrotation Wrotation\n\t\tEnd"),
                        BvhSyntaxError, 9, "unknown channel 'Wrotation'"),
    "unknown keyword": (SIMPLE.replace(b"\tJOINT Spine", b"\tBONE Spine"), BvhSyntaxError, 6, "unknown keyword"),
    "offset not numbers": (SIMPLE.replace(b"OFFSET 0 10 0", b"OFFSET 0 ten 0"), BvhSyntaxError, 8, "numbers"),
    "frames zero": (SIMPLE.replace(b"Frames: 2", b"Frames: 0"), BvhDataError, 17, "Frames: 0"),
    "frames not int": (SIMPLE.replace(b"Frames: 2", b"Frames: two"), BvhSyntaxError, 17, "integer"),
    "no frame time": (SIMPLE.split(b"Frame Time")[0], BvhSyntaxError, None, "Frame Time"),
    "truncated motion row": (SIMPLE[:-8], BvhDataError, 20, "expected 9 channel values, found 7"),
    "frames count too high": (SIMPLE.replace(b"Frames: 2", b"Frames: 3"), BvhDataError, 20, "ends after 2 rows"),
    "frames count too low": (SIMPLE.replace(b"Frames: 2", b"Frames: 1"), BvhDataError, 20, "has 2 rows"),
    "huge frames claim": (SIMPLE.replace(b"Frames: 2", b"Frames: 999999999999"), BvhDataError, 20, "ends after 2 rows"),
    "row too long": (SIMPLE.replace(b"0 0 0 0 0 0\n", b"0 0 0 0 0 0 7\n"), BvhDataError, 19, "found 10"),
    "non numeric": (SIMPLE.replace(b"40 50 60", b"40 abc 60"), BvhDataError, 20, "non-numeric value 'abc'"),
    "nan": (SIMPLE.replace(b"40 50 60", b"40 nan 60"), BvhDataError, 20, "non-finite value 'nan'"),
    "inf": (SIMPLE.replace(b"1 2 3 0", b"1 -inf 3 0"), BvhDataError, 19, "non-finite"),
    "no motion": (SIMPLE.split(b"MOTION")[0], BvhSyntaxError, None, "no MOTION"),
    "nul in data": (SIMPLE.replace(b"40 50", b"40\x0050"), NotTextError, 20, "binary"),
    "duplicate joint": (SIMPLE.replace(b"JOINT Spine", b"JOINT Hips"), BvhSyntaxError, 6, "duplicate joint name"),
    "no channels": (b"HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 0\n}\nMOTION\nFrames: 1\nFrame Time: 1\n\n",
                    UnsupportedError, None, "no CHANNELS"),
}


@pytest.mark.parametrize("case", list(BAD_CASES), ids=list(BAD_CASES))
def test_bad_input_raises_typed_error_naming_file_and_line(case):
    data, error, line, words = BAD_CASES[case]
    with pytest.raises(error) as info:
        parse_bvh(data, source="bad.bvh")
    exc = info.value
    assert isinstance(exc, IngestError) and exc.source == "bad.bvh"
    assert words in str(exc), str(exc)
    assert str(exc).startswith("bad.bvh")
    if line is not None:
        assert exc.line == line, str(exc)


def test_huge_frames_claim_does_not_allocate_for_it():
    import tracemalloc

    data = SIMPLE.replace(b"Frames: 2", b"Frames: 2000000000")
    tracemalloc.start()
    with pytest.raises(BvhDataError):
        parse_bvh(data)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 50 << 20


def test_errors_survive_pickling_for_dask():
    import pickle

    exc = BvhDataError("bad row", source="x.bvh", line=7)
    again = pickle.loads(pickle.dumps(exc))
    assert type(again) is BvhDataError and again.line == 7 and str(again) == "x.bvh:7: bad row"


# -- edge cases of real exports, and Python's float syntax that is not BVH's -----------------

def test_a_utf8_byte_order_mark_is_read():
    plain = parse_bvh(SIMPLE, source="plain.bvh")
    bom = parse_bvh(b"\xef\xbb\xbf" + SIMPLE, source="bom.bvh")
    assert np.array_equal(bom.values, plain.values) and [j.name for j in bom.joints] == ["Hips", "Spine"]


def test_a_one_line_end_site_is_read():
    one_line = SIMPLE.replace(b"\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 0 5 0\n\t\t}\n", b"\t\tEnd Site { OFFSET 0 5 0 }\n")
    assert one_line != SIMPLE
    bvh = parse_bvh(one_line, source="one-line.bvh")
    assert len(bvh.end_sites) == 1 and np.allclose(bvh.end_sites[0][1], [0, 5, 0])
    assert bvh.n_frames == 2
    with pytest.raises(BvhSyntaxError, match="End Site"):
        parse_bvh(SIMPLE.replace(b"End Site", b"End Sitex"), source="bad.bvh")


@pytest.mark.parametrize("token", [b"1_0", b'"1.0"', b"0x10", b"1.0f", b"nan", b"infinity"])
def test_python_float_syntax_is_not_a_bvh_number(token):
    for data in (SIMPLE.replace(b"40 50 60", b"40 " + token + b" 60"),    # a motion value
                 SIMPLE.replace(b"OFFSET 0 10 0", b"OFFSET 0 " + token + b" 0"),  # an offset
                 SIMPLE.replace(b"Frame Time: 0.0333333", b"Frame Time: " + token)):
        with pytest.raises(IngestError):
            parse_bvh(data, source="bad.bvh")


def test_error_messages_quote_only_an_excerpt_of_hostile_text():
    token = b"A" * 5000
    for data in (SIMPLE.replace(b"JOINT Spine", b"JOINT Hips" + token).replace(b"ROOT Hips", b"ROOT Hips" + token),
                 SIMPLE.replace(b"OFFSET 0 10 0", b"OFFSET 0 " + token + b" 0"),
                 SIMPLE.replace(b"40 50 60", b"40 " + token + b" 60"),
                 b"HIERARCHY\n" + token + b"\n"):
        with pytest.raises(IngestError) as info:
            parse_bvh(data, source="bad.bvh")
        assert len(str(info.value)) < 600, str(info.value)[:100]


def test_a_skeleton_thousands_of_joints_deep_writes_and_reads_back():
    from pdbv.ingest.bvh import BvhFile, BvhJoint

    n = 3000
    joints = [BvhJoint(f"j{i}", i - 1, np.array([0.0, 1.0, 0.0]),
                       ("Zrotation", "Xrotation", "Yrotation") if i else ("Xposition", "Yposition", "Zposition"))
              for i in range(n)]
    bvh = BvhFile(joints, [(n - 1, np.array([0.0, 1.0, 0.0]))], np.zeros((2, 3 * n)), 0.1, 10.0)
    back = parse_bvh(format_bvh(bvh), source="deep.bvh")
    assert [j.parent for j in back.joints] == list(range(-1, n - 1)) and back.end_sites[0][0] == n - 1
