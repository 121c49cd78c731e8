"""Workflows on real dask clusters: fan-out, memoization, partial reruns, failures, resumption."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import stages_for_tests  # noqa: F401  (registers t_parse, t_scale, t_sum)
from conftest import REPO, dask_processes

from pdbv.workflows import RunFailed, WorkflowError, parse_workflow, run_workflow

TESTS = Path(__file__).resolve().parent

THREE_STAGES = {
    "name": "three",
    "stages": {
        "parse": {"stage": "t_parse", "for_each": "source", "inputs": {"source": "dataset:blob"}},
        "scale": {"stage": "t_scale", "for_each": "value", "inputs": {"value": "parse"}, "params": {"factor": 3}},
        "total": {"stage": "t_sum", "inputs": {"values": "scale"}},
    },
}


def workflow(**scale_params):
    import copy

    doc = copy.deepcopy(THREE_STAGES)
    doc["stages"]["scale"]["params"].update(scale_params)
    return parse_workflow(doc, "three.yaml")


def fill(cat, n=4):
    for i in range(n):
        cat.put_bytes("ds", f"m{i}", str(i + 1).encode(), kind="blob", member=f"m{i}")


def total_of(cat, result):
    [art] = result.outputs("total")
    import json

    return json.loads(cat.get_bytes(art))


def test_three_stage_dag_fan_out_memoization_and_partial_rerun(cat, dask_client):
    fill(cat)
    first = run_workflow(cat, workflow(), "ds", client=dask_client)
    assert first.status == "succeeded" and first.ran == 9 and first.cached == 0
    assert total_of(cat, first) == {"total": 3 * (1 + 2 + 3 + 4), "n": 4, "members": '["m0", "m1", "m2", "m3"]'}
    # Lineage: total <- 4 scaled <- 4 parsed <- 4 blobs.
    [total] = first.outputs("total")
    assert {e["artifact"].kind for e in cat.lineage(total)} == {"json", "blob"}
    assert len(cat.lineage(total, depth=1)) == 4

    again = run_workflow(cat, workflow(), "ds", client=dask_client)
    assert again.ran == 0 and again.cached == 9
    assert cat.run(again.run_id)["task_records"][0]["cache_hit"]

    changed = run_workflow(cat, workflow(factor=10), "ds", client=dask_client)
    ran = {s.stage for s in changed.slots if s.status == "done"}
    assert ran == {"scale", "total"} and changed.ran == 5 and changed.cached == 4
    assert total_of(cat, changed)["total"] == 100.0
    # Back to factor 3, served from the cache: the first run's results are current again
    # (what `dataset/name`, ls and the SQL views mean), not the factor-10 ones.
    back = run_workflow(cat, workflow(), "ds", client=dask_client)
    assert back.ran == 0 and cat.get(f"ds/{total.name}").id == total.id
    assert json.loads(cat.get_bytes(f"ds/{total.name}"))["total"] == 30
    assert [a.id for a in cat.ls("ds", name=total.name)] == [total.id]

    # One new member: only its chain and the gather run.
    cat.put_bytes("ds", "m9", b"5", kind="blob", member="m9")
    grown = run_workflow(cat, workflow(factor=10), "ds", client=dask_client)
    assert sorted(s.label for s in grown.slots if s.status == "done") == ["parse[m9]", "scale[m9]", "total"]


def test_a_running_task_reports_how_far_it_is(cat, dask_client, capsys):
    from pdbv.workflows.progress import RunProgress

    cat.put_bytes("ds", "m0", b"1", kind="blob", member="m0")
    wf = parse_workflow({"name": "count", "stages": {
        "parse": {"stage": "t_parse", "for_each": "source", "inputs": {"source": "dataset:blob"}},
        "count": {"stage": "t_count", "for_each": "value", "inputs": {"value": "parse"}}}}, "count.yaml")
    events = []
    with RunProgress(2, "count", live=False) as bar:
        def progress(event, slot, result):
            events.append((event, slot.stage, result if event == "progress" else None))
            bar(event, slot, result)

        run_workflow(cat, wf, "ds", client=dask_client, progress=progress)
    reports = [r for e, stage, r in events if e == "progress"]
    # at most two reports a second: with 0.6 s per step each step is reported (the last one
    # may race the task's end, after which a report is dropped)
    done = [r["done"] for r in reports]
    assert done[:3] == [1, 2, 3] and done in ([1, 2, 3], [1, 2, 3, 4]) and {r["total"] for r in reports} == {4}
    assert all(stage == "count" for e, stage, _ in events if e == "progress")
    assert [e for e, stage, _ in events if stage == "count"][-1] == "done"
    # without a terminal: a log line at most every 10 s, so the first step's and no other before the end
    err = capsys.readouterr().err
    assert "count[m0] 1/4 steps" in err and "count[m0] 2/4" not in err and "count[m0] 3/4" not in err


def test_dry_run_reports_plan_without_running(cat, dask_client):
    fill(cat, 2)
    plan = run_workflow(cat, workflow(), "ds", dry_run=True)
    assert plan.dry_run and {s.status for s in plan.slots} == {"would-run"} and cat.runs() == []
    run_workflow(cat, workflow(), "ds", client=dask_client)
    plan = run_workflow(cat, workflow(factor=5), "ds", dry_run=True)
    assert {(s.stage, s.status) for s in plan.slots} == {("parse", "cached"), ("scale", "would-run"),
                                                          ("total", "would-run")}


def test_failing_stage_fails_the_run_and_a_fixed_rerun_resumes(cat, dask_client, tmp_path):
    fill(cat, 3)
    flag = tmp_path / "fail"
    flag.write_text("x")
    with pytest.raises(RunFailed) as info:
        run_workflow(cat, workflow(fail_if_exists=str(flag)), "ds", client=dask_client)
    assert "stage 'scale'" in str(info.value) and "asked to fail" in str(info.value)
    run = cat.run(info.value.run_id)
    assert run["status"] == "failed" and "asked to fail" in run["error"]
    statuses = {(t["stage"], t["status"]) for t in run["task_records"]}
    assert ("parse", "done") in statuses and ("scale", "failed") in statuses
    assert cat.ls("ds", kind="json", name="total") == []  # nothing downstream of the failure
    flag.unlink()
    resumed = run_workflow(cat, workflow(fail_if_exists=str(flag)), "ds", client=dask_client)
    assert resumed.status == "succeeded"
    assert {s.stage for s in resumed.slots if s.status == "cached"} == {"parse"}


def test_worker_killed_mid_run_is_survived(cat, tmp_path):
    from distributed import Client, LocalCluster

    fill(cat, 3)
    marker = tmp_path / "killed"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=50) as cluster, Client(cluster) as client:
        client.run(lambda: sys.path.insert(0, str(TESTS)))
        result = run_workflow(cat, workflow(kill_once=str(marker)), "ds", client=client)
    assert marker.exists(), "no worker was killed"
    assert result.status == "succeeded" and total_of(cat, result)["total"] == 3 * 6


def test_separately_started_scheduler_and_worker(cat):
    fill(cat, 3)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    with dask_processes(1, env) as address:
        from distributed import Client

        with Client(address, timeout="30s") as client:
            result = run_workflow(cat, workflow(), "ds", scheduler=address)
            assert result.status == "succeeded" and result.ran == 7
            assert total_of(cat, result)["total"] == 18.0
            workers = set(client.scheduler_info()["workers"])
            assert len(workers) == 1
        assert cat.runs()[0]["scheduler"] == address
        # Each task record names the worker that ran it.
        assert {t["worker"] for t in cat.run(result.run_id)["task_records"]} == workers


@pytest.mark.parametrize("change, message", [
    (lambda d: d["stages"]["parse"].update(stage="nope"), "unknown stage 'nope'"),
    (lambda d: d["stages"]["scale"]["inputs"].clear(), "missing input(s) value"),
    (lambda d: d["stages"]["scale"]["params"].update(speed=1), "unknown parameter(s) speed"),
    (lambda d: d["stages"]["scale"]["params"].update(factor="fast"), "must be a number"),
    (lambda d: d["stages"]["total"]["inputs"].update(values="nowhere"), "no such stage"),
    (lambda d: d["stages"]["parse"]["inputs"].update(source="total"), "cycle"),
    (lambda d: d["stages"]["scale"].pop("for_each"), "add 'for_each: value'"),
    (lambda d: d["stages"]["parse"]["inputs"].update(source="dataset:motion"), "takes blob"),
])
def test_validation_errors_before_anything_runs(cat, change, message):
    import copy

    doc = copy.deepcopy(THREE_STAGES)
    change(doc)
    with pytest.raises(WorkflowError) as info:
        parse_workflow(doc, "three.yaml")
    assert message in str(info.value)
    assert cat.runs() == []


def test_set_overrides_and_yaml_line_numbers(tmp_path):
    from pdbv.workflows import load_workflow

    path = tmp_path / "wf.yaml"
    path.write_text("name: wf\nstages:\n  parse:\n    stage: t_parse\n    for_each: source\n"
                    "    inputs: {source: 'dataset:blob'}\n  scale:\n    stage: t_scale\n    for_each: value\n"
                    "    inputs: {value: parse}\n")
    wf = load_workflow(path, ["scale.factor=4"])
    assert wf.stages["scale"].params == {"factor": 4} and wf.order == ["parse", "scale"]
    with pytest.raises(WorkflowError, match=r"wf\.yaml:7: stage 'scale': .*must be a number"):
        load_workflow(path, ["scale.factor=[1]"])
    with pytest.raises(WorkflowError, match="no stage 'nope'"):
        load_workflow(path, ["nope.x=1"])


def test_several_artifacts_of_a_kind_per_member_need_a_selector(cat, dask_client):
    fill(cat, 2)
    cat.put_bytes("ds", "m0.extra", b"7", kind="blob", member="m0")
    with pytest.raises(WorkflowError, match=r"member 'm0' has 2 blob artifacts .*dataset:blob\?name="):
        run_workflow(cat, workflow(), "ds", dry_run=True)
    import copy

    doc = copy.deepcopy(THREE_STAGES)
    doc["stages"]["parse"]["inputs"]["source"] = "dataset:blob?name=m[0-9]"
    result = run_workflow(cat, parse_workflow(doc, "three.yaml"), "ds", client=dask_client)
    assert total_of(cat, result)["total"] == 3 * (1 + 2)


def test_empty_dataset_is_a_clear_error(cat):
    with pytest.raises(WorkflowError, match="empty in dataset 'ds'"):
        run_workflow(cat, workflow(), "ds", dry_run=True)


def test_demo_workflow_on_ingested_samples(cat, dask_client):
    from pdbv.ingest.samples import sample_paths
    from pdbv.workflows import load_workflow
    from pdbv.workflows.ingest import ingest_paths

    files = sample_paths()[:3]
    report = ingest_paths(cat, files, "cmu", client=dask_client)
    assert not report.failed and len(report.ingested) == 3
    result = run_workflow(cat, load_workflow("demo"), "cmu", client=dask_client)
    assert result.status == "succeeded" and result.ran == 5
    rows = cat.sql("SELECT clip, frames, dofs FROM motion_summary ORDER BY clip").to_pylist()
    assert [r["clip"] for r in rows] == ["131_01", "131_02", "131_03"]
    assert [r["frames"] for r in rows] == [994, 1247, 1102]
    [report_art] = result.outputs("report")
    assert cat.get_bytes(report_art)[:8] == b"\x89PNG\r\n\x1a\n"
    again = run_workflow(cat, load_workflow("demo"), "cmu")  # no client: all cached, no cluster started
    assert again.ran == 0 and again.cached == 5


def test_derive_workflow_on_real_takes(cat, dask_client):
    from pdbv.ingest.samples import sample_paths
    from pdbv.workflows import load_workflow
    from pdbv.workflows.ingest import ingest_paths

    ingest_paths(cat, sample_paths()[:3], "cmu131", client=dask_client)  # one skeleton: the CMU 31-joint takes
    result = run_workflow(cat, load_workflow("derive"), "cmu131", client=dask_client)
    assert result.status == "succeeded" and result.ran == 5
    seg = cat.sql("SELECT _member, count(*) AS n, min(start) AS s0, max(\"end\") AS e1 FROM segments "
                  "GROUP BY 1 ORDER BY 1").to_pylist()
    assert [r["_member"] for r in seg] == ["131_01", "131_02", "131_03"]
    assert all(r["n"] >= 3 and r["s0"] == 0 for r in seg)
    assert [r["e1"] for r in seg] == [994, 1247, 1102]  # clip ends are segment boundaries
    emb = cat.get("cmu131/embedding.embedding")
    assert emb.metadata["method"] == "st-isomap" and emb.metadata["graph_components"] >= 1
    assert len(emb.metadata["eigenvalues"]) == 15
    groups = cat.sql("SELECT count(DISTINCT level1) AS g, count(*) AS n FROM groups").to_pylist()[0]
    assert 1 <= groups["g"] <= groups["n"] == sum(r["n"] for r in seg)
    probs = cat.sql("SELECT from_group, sum(probability) AS p FROM group_transitions WHERE level = 1 GROUP BY 1").to_pylist()
    assert all(abs(r["p"] - 1.0) < 1e-9 for r in probs)
    assert cat.get_bytes("cmu131/groups.report")[:4] == b"\x89PNG"
    # A different embedding method reruns only the embedding and grouping.
    again = run_workflow(cat, load_workflow("derive", ["embedding.method=pca"]), "cmu131",
                         client=dask_client)
    assert {s.stage for s in again.slots if s.status == "done"} == {"embedding", "groups"}


def test_manual_segmentation_through_seg_files(cat, dask_client, tmp_path):
    from pdbv.ingest import Segment, write_seg
    from pdbv.ingest.samples import sample_paths
    from pdbv.workflows import load_workflow
    from pdbv.workflows.ingest import ingest_paths

    takes = sample_paths()[:2]
    for take in takes:
        write_seg([Segment(s, s + 100) for s in range(0, 900, 100)], tmp_path / f"{take.stem}.seg")
    (tmp_path / "bad.seg").write_text("10 5\n")
    report = ingest_paths(cat, [*takes, tmp_path / "131_01.seg", tmp_path / "131_02.seg", tmp_path / "bad.seg"],
                          "manual", client=dask_client)
    assert [p for p, _ in report.failed] == [str(tmp_path / "bad.seg")] and "start < end" in report.failed[0][1]
    assert {a.name for a in cat.ls("manual", kind="seg")} == {"131_01.seg", "131_02.seg"}
    result = run_workflow(cat, load_workflow("derive-manual"), "manual", client=dask_client)
    assert result.status == "succeeded"
    rows = cat.sql("SELECT _member, count(*) AS n, max(\"end\") AS e FROM segments GROUP BY 1 ORDER BY 1").to_pylist()
    assert rows == [{"_member": "131_01", "n": 9, "e": 900}, {"_member": "131_02", "n": 9, "e": 900}]
    assert cat.get("manual/embedding.embedding").metadata["segments"] == 18


def test_continuous_embedding_workflow(cat, dask_client):
    from pdbv.ingest.samples import sample_paths
    from pdbv.workflows import load_workflow
    from pdbv.workflows.ingest import ingest_paths

    ingest_paths(cat, sample_paths()[:1], "cont", client=dask_client, overrides=["motion.frame_rate=30"])
    sets = ["frames.exact_max=100", "frames.landmarks=60"]
    result = run_workflow(cat, load_workflow("derive-continuous", sets), "cont", client=dask_client)
    art = cat.get("cont/frames.embedding")
    assert result.status == "succeeded" and art.metadata["landmarks"] == 60
    assert art.metadata["frames"] == 249 and art.metadata["ctn_pairs"] == 0  # the default links takes, not CTNs
    assert cat.sql("SELECT count(*) AS n FROM frame_embedding").to_pylist() == [{"n": 249}]
    result = run_workflow(cat, load_workflow("derive-continuous", sets, preset="seed"), "cont", client=dask_client)
    assert result.status == "succeeded" and cat.get("cont/frames.embedding").metadata["ctn_pairs"] > 0


def test_synthesize_and_classify_through_the_cli(tmp_path):
    from conftest import run_pdbv

    from pdbv.ingest.samples import sample_paths

    def run(*args):
        return run_pdbv(*args, catalog=tmp_path / "cat")

    run("ingest", *map(str, sample_paths()[:3]), "-d", "v", "--workers", "2")
    run("run", "pdbv", "-d", "v", "--workers", "2")
    out = run("synthesize", "v", "--frames", "3000", "--restart", "--workers", "1")
    assert "3000 of 3000 frames" in out and "v/synthesis-forward-3000f-seed0-restart.motion@1" in out
    # Short enough to end before this vocabulary's first dead end (a primitive that only ends takes).
    out = run("synthesize", "v", "--frames", "90", "--method", "concatenation", "--validity", "5", "--name", "concat",
              "--workers", "1")
    assert "v/concat.motion@1" in out
    run("synthesize", "v", "--frames", "60", "--method", "concatenation", "--validity", "5", "--name", "concat",
        "--workers", "1")
    again = run("synthesize", "v", "--frames", "90", "--method", "concatenation", "--validity", "5", "--name", "concat",
                "--workers", "1")
    assert "nothing changed" in again and "v/concat.motion@1" in again  # this run's (cached) result, not the latest
    out = run("classify", "v", "131_02.motion", "--workers", "1")
    assert "controller: [" in out and "end-effector error over them" in out and "predicted " in out
    assert "activity: n/a" in out and "won " in out  # the takes carry no labels
    from conftest import on_shared_cluster

    short = subprocess.run([str(Path(sys.executable).parent / "pdbv"), *on_shared_cluster(
                            ["synthesize", "v", "--frames", "20000", "--max-jump", "0", "--workers", "1"])], capture_output=True, text=True, timeout=300,
                           env=dict(os.environ, PDBV_CATALOG=str(tmp_path / "cat")), stdin=subprocess.DEVNULL)
    assert short.returncode == 3 and "stopped short" in short.stderr and "rad/s^3" in short.stdout
    run("export", "bvh", "v/synthesis-forward-3000f-seed0-restart.motion", "-o", str(tmp_path / "s.bvh"))
    from pdbv.catalog import Catalog
    from pdbv.ingest import read_bvh

    assert read_bvh(tmp_path / "s.bvh").n_frames == 3000
    cat = Catalog(tmp_path / "cat")
    synth = cat.get("v/synthesis-forward-3000f-seed0-restart.motion")
    assert {p.name.rsplit(".", 1)[-1] for p, _ in cat.parents(synth)} >= {"primitives", "transitions", "flowfields"}
    assert cat.sql("SELECT count(DISTINCT primitive) AS n FROM synthesis").to_pylist()[0]["n"] >= 1
    # The flowfields are rebuilt downstream with the parameters that built them.
    from pdbv.derive.vocabulary import VocabularyParams
    from pdbv.workflows.stages.synthesize import _empty_transitions, _vocabulary_models

    flows = cat.get("v/vocabulary.flowfields")
    assert flows.metadata["k"] == VocabularyParams.k and flows.metadata["support_factor"] == VocabularyParams.support_factor
    models, _, _ = _vocabulary_models(cat.read_table("v/vocabulary.primitives"), _empty_transitions(),
                                      cat.read_table(flows), {"k": 3, "support_factor": 7.5})
    assert models and all(m.k == 3 and m.support_factor == 7.5 for m in models.values())


def test_feedback_property_workflow(cat, dask_client):
    from pdbv.ingest.samples import sample_paths
    from pdbv.workflows import load_workflow
    from pdbv.workflows.ingest import ingest_paths

    ingest_paths(cat, sample_paths()[:3], "fb", client=dask_client)
    assert run_workflow(cat, load_workflow("pdbv", ["groups.method=sweep-and-prune", "groups.c_sap=0.05"]), "fb", client=dask_client).status == "succeeded"
    result = run_workflow(cat, load_workflow("feedback", ["fsynthesis.frames=1500"]), "fb", client=dask_client)
    assert result.status == "succeeded"
    [row] = cat.sql("SELECT * FROM feedback").to_pylist()
    assert row["original_primitives"] == cat.get("fb/vocabulary.primitives").metadata["primitives"]
    assert row["derived_primitives"] >= 1 and 0 <= row["matched_primitives"] <= row["derived_primitives"]
    assert 0 <= row["transitions_in_original"] <= row["mappable_transitions"] <= row["derived_transitions"]
    synth = cat.get("fb/fsynthesis.motion")
    assert synth.kind == "synthesis" and synth.metadata["frames"] == 1500


def test_a_stage_code_version_covers_the_library_code_under_it():
    import pdbv.workflows.stages  # noqa: F401 (registers the stages)
    from pdbv.workflows.registry import code_dependencies, get_stage

    deps = code_dependencies(get_stage("capture_model_motion").func)
    # Its own lazy imports, what those import, and so on; never the workflows plumbing.
    assert {"pdbv.capture.model", "pdbv.capture.nss", "pdbv.derive.isomap", "pdbv.derive.grouping",
            "pdbv.ingest.motion"} <= set(deps)
    assert not any(d.startswith("pdbv.workflows") for d in deps)
    assert "pdbv.capture.synthetic" not in deps


PROBE_STAGE = """
from pdbv.workflows.registry import stage


@stage("t_probe", inputs={"value": "blob"}, outputs={"out": "json"}, version="1")
def t_probe(*, value, params, ctx):
    from pdbv.derive._cache_probe_for_tests import VALUE

    return {"out": {"value": VALUE}}
"""


def test_editing_a_library_module_under_a_stage_is_a_cache_miss(cat, tmp_path, monkeypatch):
    from pdbv.workflows import registry

    probe = REPO / "derive" / "_cache_probe_for_tests.py"
    (tmp_path / "probe_stage.py").write_text(PROBE_STAGE)
    monkeypatch.syspath_prepend(str(tmp_path))
    # Worker processes of the runs' own clusters find the stage module through the environment.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    import probe_stage  # noqa: F401  (registers t_probe)

    cat.put_bytes("ds", "x.blob", b"x", kind="blob", member="x")
    wf = parse_workflow({"name": "probe", "stages": {"probe": {"stage": "t_probe", "for_each": "value",
                                                              "inputs": {"value": "dataset:blob"}}}}, "<probe>")

    def run():
        for cached in (registry._code_hash, registry.code_dependencies, registry._imports_of, registry._module_file):
            cached.cache_clear()  # a new process would start with none of these
        result = run_workflow(cat, wf, "ds", workers=1)
        return result.ran, cat.get("ds/x.probe").metadata, json.loads(cat.get_bytes("ds/x.probe"))["value"]

    try:
        probe.write_text("VALUE = 1\n")
        assert run()[0] == 1 and run()[0] == 0            # ran, then a cache hit
        probe.write_text("VALUE = 2  # edited\n")
        ran, _, value = run()
        assert ran == 1 and value == 2                      # the edit under the stage reran it
    finally:
        probe.unlink(missing_ok=True)


def test_a_scheduler_without_workers_is_given_up_on_after_the_timeout(cat):
    from distributed import LocalCluster

    fill(cat, 2)
    with LocalCluster(n_workers=0, processes=False, dashboard_address=":0") as empty:
        t0 = time.perf_counter()
        with pytest.raises(WorkflowError, match="has no workers: none joined within 2 s"):
            run_workflow(cat, workflow(), "ds", scheduler=empty.scheduler_address, worker_timeout=2)
        assert time.perf_counter() - t0 < 30
    assert cat.runs()[0]["status"] == "failed"
