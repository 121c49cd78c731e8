"""`pdbv demo`: the bundled samples through every stage, on one dask cluster."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import click

from ..errors import WorkflowError
from .main import Context, main
from .render import (
    cell,
    err,
    out,
    print_result,
    print_table,
)
from .run import run_named

DEMO_CATALOG = "pdbv-demo"
DEMO_DATASET = "cmu-sample"
VOCAB_DATASET = "cmu-131"
CAPTURE_DATASET = "capture-sample"
# The demo's synthetic capture: a small rig, so the main job stays quick.
CAPTURE_DEMO = {"take": "cmu_006_02", "synth": {"n_cameras": 8, "width": 320, "height": 240, "frames": 12, "step": 4,
                          "truth_resolution": 96},
                "capture": ["table.resolution=96", "silhouettes.frames_per_task=6"]}


@main.command("demo")
@click.option("--fresh", is_flag=True, help="Delete an earlier demo catalog first.")
@click.option("--workers", type=click.IntRange(1), help="Worker processes of the local cluster.")
@click.option("--scheduler", metavar="ADDRESS", help="Run on an existing dask cluster.")
@click.pass_context
def demo_cmd(click_ctx: click.Context, fresh, workers, scheduler):
    """Ingest the bundled CMU sample motions and derive a behaviour vocabulary from them.

    Three datasets: cmu-sample (all 7 bundled takes: features, a summary table and a z-function
    picture, the `demo` workflow), cmu-131 (the three takes of CMU subject 131, which share
    one skeleton: the full `pdbv` workflow, from BVH to vocabulary) and capture-sample (a
    synthetic 8-camera session filmed from cmu_006_02, then the `capture` workflow: silhouettes,
    carving, skeleton curves, a kinematic model and its motion, and that body tracked through
    every frame). Uses the catalog at
    --catalog / $PDBV_CATALOG if given, else ./pdbv-demo (created fresh). Running it again
    computes nothing and says so: every task is a cache hit.
    """
    import time

    from pdbv.ingest.samples import SAMPLES_DIR, sample_paths

    from ..ingest import ingest_paths
    from ..progress import RunProgress
    from ..runner import connect, disconnect
    from ..vocab import VocabularyRef

    t_start = time.perf_counter()
    ctx: Context = click_ctx.obj
    if ctx.catalog_location is None and not os.environ.get("PDBV_CATALOG"):
        ctx.catalog_location = DEMO_CATALOG
    location = Path(ctx.location)
    if fresh and (location / "catalog.sqlite").exists():
        shutil.rmtree(location)
        err.print(f"removed the earlier demo catalog {location}", style="dim")
    cat = ctx.open(create=True)
    files = sample_paths()
    out.print(f"[bold]pdbv demo[/bold]: {len(files)} CMU motion files bundled with pdbv ({SAMPLES_DIR / 'cmu'}), "
              f"catalog {cat.root}", soft_wrap=True)
    client = connect(scheduler, workers)
    try:
        timings = {}
        for dataset, takes in ((DEMO_DATASET, files), (VOCAB_DATASET, [p for p in files if p.name.startswith("131_")])):
            t0 = time.perf_counter()
            with RunProgress(len(takes), f"ingest into {dataset}") as progress:
                report = ingest_paths(cat, takes, dataset, progress=progress, client=client)
            if report.failed:
                raise WorkflowError("the bundled samples failed to ingest: " + "; ".join(e for _, e in report.failed))
            new = sum(1 for *_, cached in report.ingested if not cached)
            out.print(f"ingested {len(report.ingested)} motions into {dataset} ({new} new)")
            timings[f"ingest {dataset}"] = time.perf_counter() - t0
        results = {}
        for workflow, dataset in (("demo", DEMO_DATASET), ("pdbv", VOCAB_DATASET)):
            t0 = time.perf_counter()
            results[workflow] = run_named(ctx, workflow, dataset, client=client)
            print_result(results[workflow], workflow)
            timings[f"{workflow} on {dataset}"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        _demo_capture(ctx, cat, [p for p in files if p.stem == CAPTURE_DEMO["take"]], client)
        timings[f"capture on {CAPTURE_DATASET}"] = time.perf_counter() - t0
    finally:
        disconnect(client)
    summary = cat.sql("SELECT clip, frames, frame_rate AS fps, round(seconds, 2) AS seconds, dofs, "
                      "round(z_mean, 2) AS z_mean FROM motion_summary WHERE _dataset = ? ORDER BY clip", [DEMO_DATASET])
    print_table("motion_summary (DuckDB over the catalog)", summary.column_names,
           [[cell(v) for v in r.values()] for r in summary.to_pylist()])
    vocab = VocabularyRef(cat, VOCAB_DATASET)
    prims = vocab.primitives().to_pylist()
    meta = vocab.table("meta_levels").to_pylist()
    segs = cat.sql("SELECT count(*) AS n FROM segments WHERE _dataset = ?", [VOCAB_DATASET]).to_pylist()[0]["n"]
    out.print(f"\n[bold]vocabulary of {VOCAB_DATASET}[/bold]: {segs} segments -> {len(prims)} primitives "
              f"(largest: {max(p['exemplars'] for p in prims)} exemplars)")
    for lv in sorted({m["level"] for m in meta}):
        out.print(f"  meta level {lv}: {len({m['behavior'] for m in meta if m['level'] == lv})} behaviour(s)")
    take = CAPTURE_DEMO["take"]
    leaves = cat.sql("SELECT frame, count(*) AS leaves FROM skeleton_curves WHERE _dataset = ? AND kind = 'leaf' "
                     "GROUP BY frame", [CAPTURE_DATASET]).to_pandas()["leaves"]
    captured = cat.get(f"{CAPTURE_DATASET}/{take}.captured")
    curve_report = sorted(a.ref.split("@")[0] for a in cat.ls(CAPTURE_DATASET, kind="report")
                          if a.name.endswith(".curves.report"))[0]
    prefix = "pdbv" if ctx.catalog_location is None else f"pdbv --catalog {ctx.location}"
    tracked = cat.get(f"{CAPTURE_DATASET}/{take}.tracked.motion")
    tm = tracked.metadata
    out.print(f"\n[bold]capture of {CAPTURE_DATASET}[/bold]: a synthetic 8-camera session of {take} carved and "
              f"reduced to skeleton curves ({leaves.median():.0f} leaves per frame in the median), then a "
              f"{captured.metadata['joints']}-joint model and its motion ({captured.ref}, BVH-exportable), and the "
              f"tracked motion of a capsule body ({tracked.ref}: {tm['tracked_frames']} frames tracked, "
              f"{tm['initialised_frames']} initialised from NSS, fit residual {tm['residual_voxels_median']:.2f} "
              f"voxels in the median; `{prefix} imitate {tracked.ref.split('@')[0]}` plays it on the humanoid)",
              soft_wrap=True, highlight=False)
    out.print("pictures (copy them out as PNG files to open):")
    for ref in (f"{DEMO_DATASET}/report", f"{VOCAB_DATASET}/groups.report", f"{VOCAB_DATASET}/vocabulary.report",
                f"{CAPTURE_DATASET}/{take}.volumes.silhouettes_report", curve_report,
                f"{CAPTURE_DATASET}/{take}.tracked.report"):
        out.print(f"  {ctx.get_command(ref, 'pdbv-demo-reports')}", soft_wrap=True, highlight=False)
    out.print("\nqueries to try:")
    for cmd in (f"{prefix} vocab primitives {VOCAB_DATASET} --min-exemplars 2",
                f"{prefix} catalog query \"SELECT to_primitive, probability FROM transitions WHERE level = 1 "
                f"AND from_primitive = 0 ORDER BY probability DESC\"",
                f"{prefix} catalog query \"SELECT segmentation, count(*) AS primitives FROM primitives GROUP BY 1\"",
                f"{prefix} vocab export {VOCAB_DATASET} 0 -o primitive0"):
        out.print(f"  {cmd}", highlight=False, soft_wrap=True)
    total = time.perf_counter() - t_start
    out.print("\ntimings: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()) + f"; total {total:.1f} s")


def _demo_capture(ctx: Context, cat, files, client) -> None:
    """Film a bundled take with a small synthetic rig and run the capture workflow on it."""
    from ..ingest import ingest_paths
    from ..progress import RunProgress

    with RunProgress(len(files), f"ingest into {CAPTURE_DATASET}") as progress:
        ingest_paths(cat, files, CAPTURE_DATASET, progress=progress, client=client)
    take = CAPTURE_DEMO["take"]
    print_result(run_named(ctx, "capture-synth", CAPTURE_DATASET, client=client,
                           params={"synth": CAPTURE_DEMO["synth"]},
                           inputs={"synth": {"motion": f"dataset:motion?name={take}.motion"}}), "capture synth")
    print_result(run_named(ctx, "capture", CAPTURE_DATASET, client=client, overrides=CAPTURE_DEMO["capture"]), "capture")
