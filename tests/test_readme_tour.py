"""The README's tour, run top to bottom as a new user would (issue "Defects a new user
hits"): every command in its code blocks, from a fresh folder, must do what it says."""

from __future__ import annotations

import glob
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, copy_demo

from pdbv.ingest.samples import sample_paths

PDBV = str(Path(sys.executable).parent / "pdbv")


def tour_commands() -> list[str]:
    """The commands of the bash blocks between '## A five-minute tour' and the next '## '."""
    text = (REPO / "README.md").read_text()
    section = text.split("## A five-minute tour", 1)[1].split("\n## ", 1)[0]
    commands, inside = [], False
    for line in section.splitlines():
        if line.startswith("```"):
            inside = line.strip() == "```bash" if not inside else False
            continue
        if inside and line.strip():
            commands.append(line.split("  #", 1)[0].strip())
    return commands


# About 30 pdbv commands, each a fresh process. `pdbv demo` (about 90 s here) is the session's
# `demo_run`, made from an empty folder as this one; the tour goes on from a copy of what it
# left. The limit is there to catch a hang, not to time it.
@pytest.mark.timeout(900)
def test_the_tour_runs_top_to_bottom(tmp_path, demo_run):
    mocap = tmp_path / "mocap"
    (mocap / "walks").mkdir(parents=True)
    (mocap / "other").mkdir()
    takes = sample_paths()
    shutil.copy(takes[0], mocap / "walks" / "a.bvh")
    shutil.copy(takes[1], mocap / "other" / "b.bvh")
    (mocap / "walks" / "MANIFEST.tsv").write_text("path\tlabel\na.bvh\twalk\n")
    (mocap / "other" / "MANIFEST.tsv").write_text("path\tlabel\nb.bvh\thop\n")
    env = dict(os.environ)
    outputs = {}
    commands = tour_commands()
    assert len(commands) > 25 and commands[1] == "pdbv demo"
    for command in commands:
        if command.startswith("source "):
            continue
        if command.startswith("export "):
            key, _, value = command[len("export "):].partition("=")
            env[key] = value
            continue
        args = []
        for word in shlex.split(command.replace("~/mocap/", f"{mocap}/")):
            if word.startswith("ingest/samples/"):
                args.extend(sorted(glob.glob(str(REPO / word))))
            else:
                args.append(word)
        assert args[0] == "pdbv", command
        if args[1:] == ["demo"]:
            demo = copy_demo(demo_run, tmp_path)
            outputs[command] = demo.stdout + demo.stderr
            continue
        proc = subprocess.run([PDBV, *args[1:]],
                              cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600,
                              stdin=subprocess.DEVNULL)
        assert proc.returncode == 0, f"{command}\n{proc.stdout}\n{proc.stderr}"
        outputs[command] = proc.stdout + proc.stderr
    # What the comments promise.
    plan = next(v for k, v in outputs.items() if "--dry-run" in k)
    assert "1 task(s) would run, 8 cached." in plan
    rerun = next(v for k, v in outputs.items() if k.startswith("pdbv run demo -d cmu-sample --set") and "--dry" not in k)
    assert "1 task(s) ran, 8 cached" in rerun
    assert (tmp_path / "131_01.bvh").exists() and (tmp_path / "primitive0").is_dir()
    baseline = outputs["pdbv runs show last"]
    assert '"method": "pca"' in baseline and '"max_diameter": "auto"' in baseline
    labelled = outputs["pdbv catalog ls mine --where label=walk"]
    assert "a.motion" in labelled and "b.motion" not in labelled
    assert "labels from" in next(v for k, v in outputs.items() if k.startswith("pdbv ingest") and "mine" in k)
