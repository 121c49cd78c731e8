"""Property tests (hypothesis) of BVH write/read, and mutation fuzzing on real files."""

from __future__ import annotations

import numpy as np
from bvh_fuzz import fuzz
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pdbv.ingest import BvhFile, BvhJoint, format_bvh, parse_bvh
from pdbv.ingest.samples import sample_paths

CHANNELS = ["Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"]
name_chars = st.sampled_from(list("abcXYZ019_:.- "))


@st.composite
def bvh_files(draw):
    n = draw(st.integers(1, 7))
    names = draw(st.lists(st.text(name_chars, min_size=1, max_size=12).map(str.strip).filter(bool),
                          min_size=n, max_size=n, unique=True))
    joints = []
    path: list[int] = []  # BVH lists joints depth first: a parent is on the previous joint's path
    for k in range(n):
        choices = [-1, *path] if draw(st.integers(0, 5)) == 0 or not path else path
        parent = draw(st.sampled_from(choices))
        path = ([] if parent == -1 else path[: path.index(parent) + 1]) + [k]
        chans = draw(st.permutations(CHANNELS).map(lambda p: p[: draw(st.sampled_from([0, 1, 3, 6]))]))
        offset = np.array(draw(st.lists(st.floats(-500, 500, allow_nan=False), min_size=3, max_size=3)))
        joints.append(BvhJoint(names[k], parent, offset, tuple(chans)))
    if not any(j.channels for j in joints):
        joints[0].channels = ("Zrotation",)
    frames = draw(st.integers(1, 6))
    width = sum(len(j.channels) for j in joints)
    values = np.array(draw(st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=frames * width,
                                    max_size=frames * width))).reshape(frames, width)
    ends = [(k, np.array([0.0, 1.0, 0.0])) for k in range(n) if draw(st.booleans())]
    rate = float(draw(st.sampled_from([24, 25, 30, 60, 100, 120, 29.97])))
    return BvhFile(joints, ends, values, 1 / rate, rate, True)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(bvh_files(), st.sampled_from([None, 6, 3]))
def test_write_read_round_trip(bvh, precision):
    again = parse_bvh(format_bvh(bvh, precision), "prop.bvh")
    assert [(j.name, j.parent, j.channels) for j in again.joints] == [(j.name, j.parent, j.channels) for j in bvh.joints]
    tol = 0 if precision is None else 0.5 * 10**-precision * 1.001
    np.testing.assert_allclose(again.values, bvh.values, rtol=0, atol=tol)
    assert again.frame_rate == bvh.frame_rate and len(again.end_sites) == len(bvh.end_sites)


@settings(max_examples=100, deadline=None)
@given(bvh_files(), st.sampled_from([b" ", b"\t", b"  ", b" \t "]), st.sampled_from([b"\n", b"\r\n"]),
       st.booleans())
def test_any_whitespace_and_line_ends_read_the_same(bvh, sep, eol, trailing):
    text = format_bvh(bvh, None)
    head, _, rows = text.partition(b"Frame Time: ")
    ft_line, _, rows = rows.partition(b"\n")
    body = eol.join(sep.join(r.split(b" ")) + (sep if trailing else b"") for r in rows.strip().split(b"\n"))
    data = (head + b"Frame Time: " + ft_line + b"\n").replace(b"\n", eol) + body + eol
    again = parse_bvh(data, "ws.bvh")
    np.testing.assert_array_equal(again.values, bvh.values)


def test_fuzz_real_files_only_typed_errors():
    counts = fuzz(sample_paths(), cases=2000, seed=20261212)
    assert counts["ok"] + counts["error"] == 2000
    assert counts["error"] > 1000 and counts["ok"] > 10  # the mutations reach both outcomes
