"""The pdbv command line, run as users run it (subprocesses for anything that starts dask)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import SHARED_DATA, copy_demo, needs_shared_data, on_shared_cluster

from pdbv.ingest import read_bvh
from pdbv.ingest.samples import sample_paths
from pdbv.workflows.cli import main

PDBV = str(Path(sys.executable).parent / "pdbv")


def pdbv(*args, cwd, check=True, env=None):
    args = on_shared_cluster(args)
    proc = subprocess.run([PDBV, *args], cwd=cwd, capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, **(env or {})), stdin=subprocess.DEVNULL)
    if check and proc.returncode != 0:
        raise AssertionError(f"pdbv {' '.join(args)} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}")
    return proc


def _commands(group, prefix=()):
    import click

    for name, cmd in group.commands.items():
        yield (*prefix, name)
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, (*prefix, name))


@pytest.mark.parametrize("command", [(), *_commands(main)], ids=lambda c: " ".join(c) or "pdbv")
def test_every_command_has_help_that_teaches(command):
    result = CliRunner().invoke(main, [*command, "--help"])
    assert result.exit_code == 0, result.output
    assert "Usage:" in result.output and len(result.output.splitlines()) >= 4


@pytest.fixture(scope="module")
def ingested(tmp_path_factory):
    """Samples, a DeepMimic clip and one broken file ingested through the real CLI."""
    work = tmp_path_factory.mktemp("cli")
    data = work / "takes"
    data.mkdir()
    for p in sample_paths()[:2]:
        (data / p.name).write_bytes(p.read_bytes())
    broken = sample_paths()[2].read_bytes()
    (data / "broken.bvh").write_bytes(broken[: len(broken) // 2])  # truncated mid MOTION
    (data / "MANIFEST.tsv").write_text("path\tlabel\tstyle\n131_01.bvh\twalk\tnormal\n131_02.bvh\thop\tsad\n")
    from pdbv.ingest import deepmimic_clips

    proc = pdbv("ingest", str(data), deepmimic_clips()["walk"], "--dataset", "takes", "--workers", "2",
                cwd=work, check=False)
    return work, proc


def test_the_command_line_starts_without_loading_the_stages():
    """`pdbv --help` and the catalog commands load no stage (scipy.signal alone is a second);
    a stage's option defaults are read when that command runs or shows its help."""
    code = ("import sys; from click.testing import CliRunner; from pdbv.workflows.cli import main; "
            "r = CliRunner().invoke(main, ['--help']); assert r.exit_code == 0, r.output; "
            "print(sorted(m for m in sys.modules if m.startswith(('pdbv.workflows.stages', 'scipy.signal', "
            "'pdbv.derive', 'pdbv.capture'))))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "[]", proc.stdout + proc.stderr
    # the same command where the scripts folder is not on PATH
    module = subprocess.run([sys.executable, "-m", "pdbv.workflows.cli", "--help"], capture_output=True, text=True,
                            timeout=60)
    assert module.returncode == 0 and "pdbv: performance-derived" in module.stdout, module.stdout + module.stderr
    # the defaults still show, read from the stage's parameters
    import pdbv.workflows.stages  # noqa: F401  (registers the stages)
    from pdbv.workflows.cli.capture import _RENDER
    from pdbv.workflows.registry import get_stage

    render = get_stage(_RENDER).params()
    shown = " ".join(CliRunner().invoke(main, ["capture", "synth", "--help"]).output.split())
    assert f"[default: {render.n_cameras}; 2<=x<=64]" in shown
    assert f"WIDTHxHEIGHT. [default: {render.width}x{render.height}]" in shown


def test_ingest_reports_the_bad_file_and_keeps_the_good_ones(ingested):
    work, proc = ingested
    assert proc.returncode == 1
    assert "ingested 3 file(s) into takes (3 new, 0 unchanged); 1 failed." in proc.stdout
    assert "broken.bvh" in proc.stderr and "truncated" in proc.stderr and "Traceback" not in proc.stderr
    listing = json.loads(pdbv("catalog", "ls", "takes", "--json", cwd=work).stdout)
    names = sorted(a["name"] for a in listing)
    assert names == ["131_01.bvh", "131_01.motion", "131_02.bvh", "131_02.motion",
                     "humanoid3d_walk.deepmimic", "humanoid3d_walk.motion"]
    assert not any("broken" in a["name"] for a in listing)
    # The broken file's bytes were removed again: the catalog holds nothing of it.
    assert "would remove 0 unreferenced" in pdbv("catalog", "gc", cwd=work).stdout


def test_labels_from_manifest_are_queryable(ingested):
    work, _ = ingested
    rows = json.loads(pdbv("catalog", "query",
                           "SELECT name, metadata->>'label' AS label FROM artifacts WHERE kind = 'bvh' ORDER BY name",
                           "--json", cwd=work).stdout)
    assert rows == [{"name": "131_01.bvh", "label": "walk"}, {"name": "131_02.bvh", "label": "hop"}]
    hop = json.loads(pdbv("catalog", "ls", "takes", "--where", "label=hop", "--json", cwd=work).stdout)
    assert [a["name"] for a in hop] == ["131_02.bvh", "131_02.motion"]  # motions carry their labels


def test_reingest_changes_nothing_and_export_round_trips(ingested):
    work, _ = ingested
    proc = pdbv("ingest", str(sample_paths()[0]), "--dataset", "takes", "--no-manifest", "--workers", "1", cwd=work,
                check=False)
    assert proc.returncode == 0 and "(0 new, 1 unchanged)" in proc.stdout
    out = work / "131_01.bvh"
    proc = pdbv("export", "bvh", "takes/131_01.motion", "-o", str(out), cwd=work)
    assert "994 frames" in proc.stdout
    exported, original = read_bvh(out), read_bvh(sample_paths()[0])
    assert exported.n_frames == original.n_frames and exported.frame_rate == 120.0
    assert [j.name for j in exported.joints] == [j.name for j in original.joints]


def test_catalog_commands(ingested):
    work, _ = ingested
    show = json.loads(pdbv("catalog", "show", "takes/131_01.motion", "--json", cwd=work).stdout)
    assert show["parents"] == [{"ref": "takes/131_01.bvh@1", "role": "source"}]
    assert show["metadata"]["frames"] == 994 and show["metadata"]["skeleton_family"] == "cmu-31"
    lineage = pdbv("catalog", "lineage", "takes/131_01.bvh", "--down", cwd=work).stdout
    assert "takes/131_01.motion@1" in lineage
    assert "takes/131_01.motion@1 -> version 1" not in pdbv("catalog", "tag", "takes/131_01.motion@1", "good",
                                                             cwd=work).stdout
    assert json.loads(pdbv("catalog", "log", "takes/131_01.motion", "--json", cwd=work).stdout)[0]["tags"] == ["good"]
    assert "verify ok" in pdbv("catalog", "verify", cwd=work).stdout
    runs = json.loads(pdbv("runs", "ls", "--json", cwd=work).stdout)
    assert runs[0]["workflow"] == "ingest"
    shown = pdbv("runs", "show", str(runs[-1]["id"]), cwd=work).stdout
    assert "broken" in shown and "failed" in shown


def test_errors_are_one_clear_line_and_nonzero(tmp_path):
    proc = pdbv("catalog", "show", "../etc/passwd", cwd=tmp_path, check=False, env={"PDBV_CATALOG": str(tmp_path / "c")})
    assert proc.returncode != 0
    assert "pdbv: error:" in proc.stderr and "Traceback" not in proc.stderr
    proc = pdbv("run", "no-such-workflow", "--dataset", "x", cwd=tmp_path, check=False)
    assert proc.returncode == 2 and "no workflow 'no-such-workflow'" in proc.stderr
    proc = pdbv("--debug", "catalog", "show", "x/y", cwd=tmp_path, check=False, env={"PDBV_CATALOG": str(tmp_path / "c")})
    assert "Traceback" in proc.stderr


def test_a_catalog_that_does_not_exist_is_refused_not_created(tmp_path):
    from pdbv.catalog import NotFoundError, open_catalog

    typo = tmp_path / "pdbv-dmeo"
    for command in (["catalog", "ls"], ["vocab", "ls"], ["runs", "ls"]):
        proc = pdbv("--catalog", str(typo), *command, cwd=tmp_path, check=False)
        assert proc.returncode != 0 and "no catalog at" in proc.stderr and str(typo) in proc.stderr
    with pytest.raises(NotFoundError, match="no catalog at"):
        open_catalog(typo)
    assert not typo.exists()  # nothing was made by asking
    sample = str(sample_paths()[0])
    made = pdbv("--catalog", str(typo), "ingest", sample, "-d", "d", "--workers", "1", cwd=tmp_path)
    assert f"created catalog {typo}" in made.stderr and (typo / "catalog.sqlite").exists()
    again = pdbv("--catalog", str(typo), "ingest", sample, "-d", "d", "--workers", "1", cwd=tmp_path)
    assert "created catalog" not in again.stderr
    assert open_catalog(typo).datasets() and open_catalog(tmp_path / "new", create=True).datasets() == []


def test_demo_runs_and_rerun_changes_nothing(tmp_path, demo_run):
    first = copy_demo(demo_run, tmp_path)  # `pdbv demo --workers 2` from an empty folder
    assert "ingested 7 motions into cmu-sample (7 new)" in first.stdout
    assert "9 task(s) ran, 0 cached" in first.stdout and "131_01" in first.stdout
    assert "vocabulary of cmu-131: " in first.stdout and "primitives" in first.stdout
    # not degenerate: at most half the primitives single exemplars, and a meta level that groups
    n_prims = int(re.search(r"segments -> (\d+) primitives", first.stdout).group(1))
    behaviours = int(re.search(r"meta level 2: (\d+) behaviour", first.stdout).group(1))
    assert 1 < behaviours < n_prims
    assert "capture of capture-sample: " in first.stdout and "capture-sample/cmu_006_02.captured" in first.stdout
    # the tracked motion, frame by frame: the 12 filmed frames tracked or initialised
    tracked = re.search(r"tracked\.motion@\d+: (\d+) frames tracked, (\d+) initialised from NSS", first.stdout)
    assert tracked and int(tracked.group(1)) + int(tracked.group(2)) == 12, first.stdout
    assert (tmp_path / "pdbv-demo" / "catalog.sqlite").exists()
    again = pdbv("demo", cwd=tmp_path)
    # demo 9 tasks, capture 10 (with its tracking), pdbv 10 (with its evaluation), all cached; and the
    # synthetic session's one
    assert again.stdout.count("nothing changed: 0 tasks ran, 9 cached.") == 1
    assert again.stdout.count("nothing changed: 0 tasks ran, 10 cached.") == 2
    assert "nothing changed: 0 tasks ran, 1 cached." in again.stdout
    listing = json.loads(pdbv("--catalog", "pdbv-demo", "vocab", "ls", "--json", cwd=tmp_path).stdout)
    assert [(v["dataset"], v["segmentation"]) for v in listing] == [("cmu-131", "kinematic-centroid")]
    prims = json.loads(pdbv("--catalog", "pdbv-demo", "vocab", "primitives", "cmu-131", "--json", cwd=tmp_path).stdout)
    assert len(prims) == n_prims and sum(p["exemplars"] == 1 for p in prims) <= n_prims / 2
    assert sum(p["exemplars"] for p in prims) == json.loads(pdbv(
        "--catalog", "pdbv-demo", "catalog", "query", "SELECT count(*) AS n FROM segments WHERE _dataset = 'cmu-131'",
        "--json", cwd=tmp_path).stdout)[0]["n"]
    def query(sql):
        return json.loads(pdbv("--catalog", "pdbv-demo", "catalog", "query", sql, "--json", cwd=tmp_path).stdout)

    big = query("SELECT primitive FROM primitives WHERE _dataset = 'cmu-131' AND exemplars >= 2 AND c_ctn = 10")
    assert sorted(r["primitive"] for r in big) == sorted(p["primitive"] for p in prims if p["exemplars"] >= 2)
    follow = query("SELECT to_primitive, probability FROM transitions WHERE level = 1 AND from_primitive = 0")
    assert follow and abs(sum(r["probability"] for r in follow) - 1.0) < 1e-9
    assert query("SELECT segmentation, count(*) AS n FROM primitives GROUP BY 1") == [
        {"segmentation": "kinematic-centroid", "n": len(prims)}]
    out = pdbv("--catalog", "pdbv-demo", "vocab", "export", "cmu-131", "0", "-o", str(tmp_path / "p0"), "--samples", "2",
               cwd=tmp_path)
    files = sorted((tmp_path / "p0").glob("*.bvh"))
    assert len(files) == prims[0]["exemplars"] + 2 and "wrote" in out.stdout
    assert all(read_bvh(f).n_frames > 1 for f in files)
    plan = pdbv("--catalog", "pdbv-demo", "run", "demo", "-d", "cmu-sample", "--set", "summary.lowpass_hz=2.0",
                "--dry-run", cwd=tmp_path).stdout
    assert "1 task(s) would run, 8 cached." in plan
    # the demo's pictures come out as PNG files by the commands it prints
    get = next(line.strip() for line in first.stdout.splitlines() if "catalog get cmu-131/groups.report" in line)
    assert get == "pdbv --catalog pdbv-demo catalog get cmu-131/groups.report -o pdbv-demo-reports/cmu-131/"
    pdbv(*get.split()[1:], cwd=tmp_path)
    png = tmp_path / "pdbv-demo-reports" / "cmu-131" / "groups.report.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = pdbv(*get.split()[1:], cwd=tmp_path, check=False)
    assert again.returncode == 2 and "exists (--force replaces it)" in again.stderr
    pdbv("--catalog", "pdbv-demo", "catalog", "get", "cmu-131/131_01.motion", "-o", "t.parquet", cwd=tmp_path)
    import pyarrow.parquet as pq

    assert pq.read_table(tmp_path / "t.parquet").num_rows == 994
    # the table names its source file, not where the ingesting machine kept it
    header = pq.read_schema(tmp_path / "t.parquet").metadata[b"pdbv.motion"]
    assert b'"source": "131_01.bvh"' in header and str(sample_paths()[0].parent).encode() not in header
    # the capture sample in Rerun: session, silhouettes over its images, volumes, curves and the
    # tracked motion on one timeline
    take = "capture-sample/cmu_006_02"
    refs = [f"{take}.synth.session", f"{take}+f00000-00006.silhouettes", f"{take}+f00006-00012.silhouettes",
            f"{take}.volumes.volumes", f"{take}+f00000-00006.curves.curves", f"{take}+f00006-00012.curves.curves",
            f"{take}.tracked.motion"]
    pdbv("--catalog", "pdbv-demo", "view", *refs, "-o", "capture.rrd", cwd=tmp_path)
    from conftest import rerun_recording_summary

    summary = rerun_recording_summary(tmp_path / "capture.rrd")
    world = "/world/capture-sample/cmu_006_02"
    cameras = sorted(e.rsplit("/", 2)[1] for e in summary if e.endswith("/image"))
    assert len(cameras) == 8
    def ms(entity):  # the tracked motion's times are k / frame rate, the session's its clock's
        return {round(t, 3) for t in summary[entity]["times"]}

    frames = ms(f"{world}.synth.session/cam0/image")
    assert len(frames) == 12
    for entity in ([f"{world}.synth.session/{c}/{what}" for c in cameras for what in ("image", "silhouette")]
                   + [f"{world}.volumes.volumes", f"{world}.curves.curves/nodes", f"{world}.tracked.motion/joints"]):
        assert ms(entity) == frames, entity


@needs_shared_data
def test_ingest_bandai_with_options(tmp_path):
    files = sorted((SHARED_DATA / "bandai-namco-1").glob("dataset-1_bow_*.bvh"))[:2]
    pdbv("ingest", *map(str, files), "-d", "bn", "--frame-rate", "15", "--dofs", "body", "--canonical",
         "--workers", "1", cwd=tmp_path)
    arts = json.loads(pdbv("catalog", "ls", "bn", "--kind", "motion", "--json", cwd=tmp_path).stdout)
    assert len(arts) == 2 and all(a["metadata"]["frame_rate"] == 15.0 for a in arts)
    assert arts[0]["metadata"]["label"] == "bow" and arts[0]["parameters"]["canonical"] is True
    cols = json.loads(pdbv("catalog", "query", "SELECT * FROM motion LIMIT 1", "--json", cwd=tmp_path).stdout)[0]
    assert "left_shoulder.qw" in cols and "UpperArm_L.qw" not in cols


def test_every_command_with_json_has_csv_and_they_hold_the_same_records(tmp_path):
    import csv
    import io

    import click

    def command(path):
        cmd = main
        for name in path:
            cmd = cmd.commands[name]
        return cmd

    with_json = [c for c in _commands(main) if not isinstance(command(c), click.Group)
                 and any("--json" in p.opts for p in command(c).params)]
    assert len(with_json) >= 19
    for c in with_json:
        assert any("--csv" in p.opts for p in command(c).params), f"pdbv {' '.join(c)} has --json but no --csv"
    for args in (["workflows", "ls"], ["workflows", "stages"]):
        records = json.loads(pdbv(*args, "--json", cwd=tmp_path).stdout)
        rows = list(csv.DictReader(io.StringIO(pdbv(*args, "--csv", cwd=tmp_path).stdout)))
        assert len(rows) == len(records) and set(rows[0]) == set(records[0])
        first = records[0]
        for key, value in first.items():  # lists and objects as JSON text, the rest as text
            cell = rows[0][key]
            assert (json.loads(cell) == value) if isinstance(value, (dict, list)) else cell == ("" if value is None
                                                                                                else str(value))


def test_listings_piped_are_tab_separated_and_have_json(tmp_path):
    # stdout is a pipe here: one header row, then one row per item, no line broken inside a cell
    listing = pdbv("workflows", "ls", cwd=tmp_path).stdout.splitlines()
    assert listing[0].split("\t") == ["workflow", "stages", "description"]
    assert all(len(line.split("\t")) == 3 for line in listing[1:])
    names = [line.split("\t")[0] for line in listing[1:]]
    as_json = json.loads(pdbv("workflows", "ls", "--json", cwd=tmp_path).stdout)
    assert [w["workflow"] for w in as_json] == names and "pdbv" in names
    assert next(w for w in as_json if w["workflow"] == "pdbv")["stages"][-1] == "evaluation"
    stages = {s["stage"]: s for s in json.loads(pdbv("workflows", "stages", "--json", cwd=tmp_path).stdout)}
    assert stages["segment_motion"]["parameters"]["substructures"] == ["right_arm", "left_arm", "right_leg", "left_leg"]
    assert stages["embed_segments"]["parameters"]["features"] == "positions"
    rows = pdbv("workflows", "stages", cwd=tmp_path).stdout.splitlines()
    assert len(rows) == len(stages) + 1 and all(len(r.split("\t")) == 5 for r in rows)
