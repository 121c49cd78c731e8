"""The benchmarks' own data tools, on bundled takes: what they write must read back as takes."""

from __future__ import annotations

import csv
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from pdbv.ingest.bvh import read_bvh
from pdbv.ingest.samples import sample_paths

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import repeated_takes  # noqa: E402


@pytest.fixture
def two_takes(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    takes = [p for p in sample_paths() if p.name.startswith("131_")][:2]
    for p in takes:
        shutil.copy(p, data / p.name)
    (data / "MANIFEST.tsv").write_text("path\tlabel\tstyle\tbytes\n" + "".join(
        f"{p.name}\twalk\t{p.stem}\t1\n" for p in takes))
    return data, takes


@pytest.mark.parametrize("variation", repeated_takes.VARIATIONS)
def test_repeated_takes_are_readable_takes_that_differ_like_repetitions(tmp_path, two_takes, variation):
    data, takes = two_takes
    out = tmp_path / variation
    rows = repeated_takes.write_repeated(data, out, copies=2, variation=variation, amount=5.0)
    assert len(rows) == 6
    with open(out / "MANIFEST.tsv", newline="") as f:
        listed = list(csv.DictReader(f, delimiter="\t"))
    assert [r["path"] for r in listed] == [r["path"] for r in rows] and "bytes" not in listed[0]
    assert {r["style"] for r in listed} == {p.stem for p in takes} and {r["copy"] for r in listed} == {"0", "1", "2"}
    original = read_bvh(takes[0])
    first = read_bvh(out / f"{takes[0].stem}_rep0.bvh")
    assert np.allclose(first.values, original.values, atol=1e-5)  # the take itself, as written
    for copy in (1, 2):
        again = read_bvh(out / f"{takes[0].stem}_rep{copy}.bvh")
        assert [j.name for j in again.joints] == [j.name for j in original.joints]
        assert 0.8 * original.n_frames < again.n_frames < 1.25 * original.n_frames
        assert np.isfinite(again.values).all()
        n = min(again.n_frames, original.n_frames)
        assert not np.allclose(again.values[:n], original.values[:n])
    # Seeded: the same call writes the same files.
    repeated_takes.write_repeated(data, tmp_path / "again", copies=2, variation=variation, amount=5.0)
    name = f"{takes[1].stem}_rep2.bvh"
    assert (tmp_path / "again" / name).read_bytes() == (out / name).read_bytes()


def test_repeated_takes_need_a_manifest_and_a_known_variation(tmp_path, two_takes):
    data, _ = two_takes
    with pytest.raises(SystemExit, match="no manifest"):
        repeated_takes.write_repeated(tmp_path, tmp_path / "out")
    with pytest.raises(ValueError, match="variation 'jitter'"):
        repeated_takes.write_repeated(data, tmp_path / "out", variation="jitter")
    with pytest.raises(SystemExit, match="no BVH takes with label"):
        repeated_takes.write_repeated(data, tmp_path / "out", only=["dance"])
