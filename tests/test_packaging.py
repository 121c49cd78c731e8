"""The installed layout: one namespace, pdbv (issue "One house", part 1)."""

from __future__ import annotations

import os
import subprocess
import sys

from conftest import REPO


def test_a_non_editable_install_holds_pdbv_and_its_dist_info_only(tmp_path):
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--no-deps",
                    "--target", str(target), str(REPO)], check=True, capture_output=True, timeout=300)
    entries = sorted(p.name for p in target.iterdir() if p.name != "bin")  # bin: --target's console script
    assert len(entries) == 2 and entries[0] == "pdbv" and entries[1].startswith("pdbv-") \
        and entries[1].endswith(".dist-info"), entries
    assert (target / "pdbv" / "workflows" / "specs" / "demo.yaml").exists()
    assert len(list((target / "pdbv" / "ingest" / "samples" / "cmu").glob("*.bvh"))) == 7
    probe = ("import pdbv.derive, pdbv.workflows.cli, pdbv.ingest.samples as s; "
             "print(pdbv.derive.__file__); print(len(s.sample_paths()))\n"
             "try:\n    import catalog\n    print('catalog importable')\nexcept ImportError:\n    print('no catalog')")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    out = subprocess.run([sys.executable, "-c", probe], cwd=elsewhere, capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, PYTHONPATH=str(target))).stdout.split()
    assert out == [str(target / "pdbv" / "derive" / "__init__.py"), "7", "no", "catalog"], out
