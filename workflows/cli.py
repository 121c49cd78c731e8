"""The ``pdbv`` command line."""

from __future__ import annotations

import json
import logging
import os
import shutil
import sys
import traceback
from pathlib import Path

import click
from rich.console import Console
from rich.table import Table

from pdbv.catalog import Catalog, CatalogError, StorageError, parse_ref, sanitize_name
from pdbv.catalog.objects import GC_GRACE_S

from .errors import RunFailed, WorkflowError
from .runner import WORKER_TIMEOUT_S

log = logging.getLogger("pdbv")
out = Console(soft_wrap=True)
err = Console(stderr=True, soft_wrap=True)

DEFAULT_CATALOG = ".pdbv"
DEMO_CATALOG = "pdbv-demo"
DEMO_DATASET = "cmu-sample"
VOCAB_DATASET = "cmu-131"
CAPTURE_DATASET = "capture-sample"
# The demo's synthetic capture: a small rig, so the main job stays quick.
CAPTURE_DEMO = {"take": "cmu_006_02", "synth": {"n_cameras": 8, "width": 320, "height": 240, "frames": 12, "step": 4,
                          "truth_resolution": 96},
                "capture": ["table.resolution=96", "silhouettes.frames_per_task=6"]}
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_SHORT = 3  # the command ran but its result is short of what was asked (a synthesis dead end)


class Context:
    def __init__(self, catalog: str | None, debug: bool):
        self.catalog_location = catalog
        self.debug = debug

    @property
    def location(self) -> str:
        return self.catalog_location or os.environ.get("PDBV_CATALOG") or DEFAULT_CATALOG

    def open(self, create: bool = False) -> Catalog:
        return Catalog(self.location, create=create)


pass_ctx = click.make_pass_decorator(Context)


def _json(value) -> None:
    click.echo(json.dumps(value, indent=2, sort_keys=True, default=str))


def _table(title: str | None, columns: list[str], rows: list[list]) -> None:
    table = Table(title=title, show_lines=False, header_style="bold")
    for c in columns:
        table.add_column(c, overflow="fold")
    for r in rows:
        table.add_row(*["" if v is None else str(v) for v in r])
    out.print(table)


def _human_size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


class PdbvGroup(click.Group):
    """Runs a command and turns known errors into one clear line and a non-zero exit."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException):
            raise
        except Exception as exc:
            debug = isinstance(ctx.obj, Context) and ctx.obj.debug
            if debug:
                traceback.print_exc()
            from pdbv.capture.errors import CaptureError
            from pdbv.derive.errors import DeriveError
            from pdbv.ingest import IngestError
            from pdbv.synthesize.errors import SynthesizeError

            known = (CatalogError, WorkflowError, RunFailed, IngestError, CaptureError, DeriveError, SynthesizeError,
                     OSError)
            prefix = "" if isinstance(exc, known) else f"{type(exc).__name__}: "
            err.print(f"[bold red]pdbv: error:[/bold red] {prefix}{exc}", highlight=False, markup=True, soft_wrap=True)
            if not debug:
                err.print("(run with --debug for the traceback)", style="dim")
            sys.exit(EXIT_USAGE if isinstance(exc, WorkflowError) else EXIT_FAILED)


@click.group(cls=PdbvGroup, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.option("--catalog", "catalog", metavar="PATH", default=None,
              help="Catalog directory. Default: $PDBV_CATALOG, else ./.pdbv")
@click.option("--debug", is_flag=True, help="Log everything and show tracebacks on errors.")
@click.option("-v", "--verbose", is_flag=True, help="Log progress details (INFO).")
@click.version_option(package_name="pdbv")
@click.pass_context
def main(ctx: click.Context, catalog: str | None, debug: bool, verbose: bool) -> None:
    """pdbv: performance-derived behavior vocabularies from motion capture.

    Ingest motion (BVH files, DeepMimic clips), run workflow DAGs over datasets as dask
    tasks, and query every artifact they produce, versioned with its lineage, in a catalog.

    \b
    Start here:
      pdbv demo                                 ingest the bundled CMU samples, run the demo
      pdbv ingest data/ --dataset mocap         normalize your BVH files into a dataset
      pdbv run demo --dataset mocap             run a workflow over it
      pdbv catalog ls mocap                     what is in the catalog
      pdbv catalog query "SELECT * FROM motion_summary"
    """
    level = logging.DEBUG if debug else logging.INFO if verbose else logging.WARNING
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not debug:
        # dask configures its loggers when it is first imported; this must come before that.
        os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "error")
    ctx.obj = Context(catalog, debug)


# -- run -----------------------------------------------------------------------------------

def _print_result(result, title: str) -> None:
    from .runner import RunResult

    assert isinstance(result, RunResult)
    if result.dry_run:
        rows = [[s.stage, s.member or "-", s.status, (s.key or "")[:12]] for s in result.slots]
        _table(f"plan: {title} on {result.dataset}", ["stage", "member", "status", "task key"], rows)
        would = sum(1 for s in result.slots if s.status == "would-run")
        out.print(f"{would} task(s) would run, {result.cached} cached.")
        return
    ran, cached, failed = result.ran, result.cached, len(result.failed)
    skipped = result.count("skipped")
    if ran == 0 and not failed:
        out.print(f"run {result.run_id}: nothing changed: 0 tasks ran, {cached} cached.")
    else:
        out.print(f"run {result.run_id} {result.status}: {ran} task(s) ran, {cached} cached"
                  + (f", {failed} failed" if failed else "") + (f", {skipped} skipped" if skipped else "")
                  + f" in {result.seconds:.1f} s.")
    for slot, artifact, warning in result.warnings():
        err.print(f"[yellow]warning:[/yellow] {slot.label} ({artifact.name}): {warning}", highlight=False,
                  soft_wrap=True)


def _execute(ctx: Context, wf, dataset: str, *, run_parameters: dict, client=None, scheduler=None, workers=None,
             keep_going: bool = False, worker_timeout: float = WORKER_TIMEOUT_S, dry_run: bool = False):
    """The one way the CLI runs a workflow: a Runner on the catalog, with a progress bar, on
    ``client`` (the demo's shared cluster), an existing ``scheduler``, or a local cluster."""
    from .progress import RunProgress
    from .runner import Runner

    runner = Runner(ctx.open(create=True), wf, dataset, client=client, scheduler=scheduler, workers=workers,
                    keep_going=keep_going, worker_timeout=worker_timeout)
    try:
        if dry_run:
            return runner.dry_run()
        with RunProgress(len(runner.slots), f"{wf.name} on {dataset}") as progress:
            runner.progress = progress
            return runner.run(run_parameters)
    finally:
        runner.close()


def _run(ctx: Context, name: str, dataset: str, overrides, scheduler, workers, dry_run, keep_going,
         worker_timeout: float):
    from .spec import load_workflow

    wf = load_workflow(name, overrides)
    return _execute(ctx, wf, dataset, scheduler=scheduler, workers=workers, keep_going=keep_going,
                    worker_timeout=worker_timeout, dry_run=dry_run,
                    run_parameters={"overrides": list(overrides), "workflow_file": wf.path})


@main.command("run")
@click.argument("workflow")
@click.option("--dataset", "-d", required=True, help="Dataset to run over.")
@click.option("--set", "overrides", multiple=True, metavar="STAGE.PARAM=VALUE",
              help="Override a stage parameter (value read as YAML: 3, 0.5, true, [a, b]). Repeatable.")
@click.option("--scheduler", metavar="ADDRESS", help="Run on an existing dask cluster (tcp://host:8786).")
@click.option("--worker-timeout", type=click.FloatRange(0), default=WORKER_TIMEOUT_S, show_default=True,
              metavar="SECONDS", help="With --scheduler: how long to wait for a first worker to join a "
              "cluster that has none before giving up.")
@click.option("--workers", type=click.IntRange(1), help="Worker processes of the local cluster (default: one per core).")
@click.option("--dry-run", is_flag=True, help="Print the plan (what would run, what is cached) and stop.")
@click.option("--keep-going", is_flag=True, help="Run every task that does not depend on a failed one.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@pass_ctx
def run_cmd(ctx: Context, workflow, dataset, overrides, scheduler, worker_timeout, workers, dry_run, keep_going,
            as_json):
    """Run WORKFLOW (a bundled name such as `demo`, or a .yaml/.toml file) over a dataset.

    Tasks whose stage, code, parameters and inputs are unchanged since a finished run are
    cache hits and do not run; changing one parameter reruns only what depends on it.
    Without --scheduler a local dask cluster is started (only if a task must run).

    \b
    Examples:
      pdbv run demo --dataset cmu-sample
      pdbv run demo -d cmu-sample --set summary.lowpass_hz=2.0 --dry-run
      pdbv run my-flow.yaml -d mocap --scheduler tcp://10.0.0.5:8786
    """
    try:
        result = _run(ctx, workflow, dataset, overrides, scheduler, workers, dry_run, keep_going, worker_timeout)
    except RunFailed as exc:
        if ctx.debug:
            _print_tracebacks(exc.failures)
        err.print(f"[bold red]pdbv: run {exc.run_id} failed:[/bold red] {exc}", highlight=False)
        err.print(f"(what finished is committed; fix the cause and rerun to resume; details: pdbv runs show {exc.run_id})",
                  style="dim")
        sys.exit(EXIT_FAILED)
    if as_json:
        _json(dict(run_id=result.run_id, status=result.status, ran=result.ran, cached=result.cached,
                   tasks=[dict(stage=s.stage, member=s.member, status=s.status, seconds=s.seconds,
                               error=s.error, task_key=s.key,
                               outputs={k: (v.artifact.ref if v.artifact else None) for k, v in s.outputs.items()})
                          for s in result.slots]))
    else:
        _print_result(result, workflow)
    if result.failed:
        sys.exit(EXIT_FAILED)


# -- ingest / export -------------------------------------------------------------------------

@main.command("ingest")
@click.argument("paths", nargs=-1, required=True, type=click.Path(exists=True))
@click.option("--dataset", "-d", required=True, help="Dataset to ingest into (created if new).")
@click.option("--units", type=click.Choice(["auto", "m", "cm", "mm", "inch", "cmu"]), default="auto", show_default=True,
              help="Length unit of the files. auto: by known source (Bandai Namco cm, CMU 31-joint the CMU unit "
                   "0.0564 m, IClone CMU cm), else cm.")
@click.option("--frame-rate", type=float, help="Resample to this rate (fps): slerp rotations.")
@click.option("--dofs", type=click.Choice(["full", "body", "upper-body"]), default="full", show_default=True,
              help="Joint preset: body drops fingers, toes, twist bones and dummy roots.")
@click.option("--joints", metavar="A,B,...", help="Explicit joint list (source names); overrides --dofs.")
@click.option("--no-global-motion", is_flag=True, help="Hold the root at its first-frame pose (the seed's 42 vs 48 DOF).")
@click.option("--canonical", is_flag=True, help="Rename joints to canonical names (left_shoulder, ...).")
@click.option("--manifest", type=click.Path(exists=True, dir_okay=False),
              help="TSV/CSV of labels per file (a 'path' column) for every file. Default: each file takes the "
                   "MANIFEST.tsv of its own folder (or of one of the two folders above it).")
@click.option("--no-manifest", is_flag=True, help="Do not look for a MANIFEST.tsv.")
@click.option("--follow-links", is_flag=True,
              help="In folders, also follow symbolic links that lead out of the folder (not followed by default).")
@click.option("--scheduler", metavar="ADDRESS", help="Run on an existing dask cluster.")
@click.option("--workers", type=click.IntRange(1), help="Worker processes of the local cluster.")
@click.option("--dry-run", is_flag=True, help="List what would be ingested and what is already there.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@pass_ctx
def ingest_cmd(ctx: Context, paths, dataset, units, frame_rate, dofs, joints, no_global_motion, canonical,
               manifest, no_manifest, follow_links, scheduler, workers, dry_run, as_json):
    """Ingest BVH files, DeepMimic clips and capture sessions (files or folders, recursively).

    Each file becomes a source artifact (its bytes as given) and a normalized `motion`
    (Parquet: metres, unit quaternions) with lineage to it, one dask task per file. A file
    that fails (does not parse, cannot be read or stored) is reported with file, line and
    reason, and leaves nothing in the catalog; the others are still ingested. Re-ingesting
    unchanged files does nothing. Symbolic links in a folder that lead out of it are
    reported and not followed unless --follow-links.

    \b
    Examples:
      pdbv ingest ~/mocap/cmu --dataset cmu
      pdbv ingest take1.bvh take2.bvh -d session7 --units cm --frame-rate 30 --dofs body --canonical
    """
    from .ingest import ingest_paths
    from .progress import RunProgress

    overrides = [f"motion.units={units}", f"motion.dofs={dofs}"]
    if frame_rate:
        overrides.append(f"motion.frame_rate={frame_rate}")
    if joints:
        overrides.append("motion.joints=" + json.dumps([j.strip() for j in joints.split(",") if j.strip()]))
    if no_global_motion:
        overrides.append("motion.global_motion=false")
    if canonical:
        overrides.append("motion.canonical=true")
    from .ingest import IngestReport, collect_sources

    sources = collect_sources(paths, follow_links=follow_links, skipped=[])
    try:
        cat = ctx.open(create=True)
    except StorageError as exc:  # no file can go in: say so for each, as for any other failure
        cat, report = None, IngestReport(None, failed=[(str(p), f"{type(exc).__name__}: {exc}") for p, _ in sources])
    if cat is not None:
        with RunProgress(len(sources), f"ingest into {dataset}") as progress:
            report = ingest_paths(cat, paths, dataset, overrides=overrides, manifest=manifest, scheduler=scheduler,
                                  workers=workers, progress=None if dry_run else progress, dry_run=dry_run,
                                  follow_links=follow_links, auto_manifests=manifest is None and not no_manifest)
    for found in report.manifests:
        err.print(f"labels from {found}", style="dim", highlight=False)
    if ctx.debug and report.result is not None:
        _print_tracebacks(report.result.failed)
    if as_json:
        _json(dict(run_id=report.result.run_id if report.result and not report.result.dry_run else None,
                   ingested=[dict(path=p, motion=r, cached=c) for p, r, c in report.ingested],
                   failed=[dict(path=p, error=e) for p, e in report.failed]))
    elif dry_run and report.result is not None:
        _print_result(report.result, "ingest")
    else:
        new = sum(1 for _, _, c in report.ingested if not c)
        out.print(f"ingested {len(report.ingested)} file(s) into {dataset} ({new} new, "
                  f"{len(report.ingested) - new} unchanged); {len(report.failed)} failed.")
        for path, error in report.failed:
            err.print(f"[red]failed[/red] {path}: {error}", highlight=False)
    if report.failed:
        sys.exit(EXIT_FAILED)


@main.group("export")
def export_group():
    """Write catalog artifacts out in other formats."""


@export_group.command("bvh")
@click.argument("ref")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="BVH file to write.")
@click.option("--units", type=click.Choice(["m", "cm", "mm", "inch", "cmu"]),
              help="Length unit. Default: the one `pdbv ingest --units auto` assumes for the skeleton (a known "
                   "source's, else cm), so the file reads back at its own scale.")
@click.option("--precision", type=click.IntRange(1, 12), default=6, show_default=True, help="Decimals of channel values.")
@pass_ctx
def export_bvh(ctx: Context, ref, output, units, precision):
    """Write motion REF (dataset/name[@version|@tag]) as a BVH file.

    \b
    Example:
      pdbv export bvh cmu-sample/131_01.motion -o 131_01.bvh
    """
    from pdbv.ingest import motion_to_bvh, table_to_motion, write_bvh
    from pdbv.ingest.skeletons import resolve_units

    cat = ctx.open()
    art = cat.get(ref)
    if art.kind not in ("motion", "synthesis"):
        raise CatalogError(f"{art.ref} is a {art.kind}, not a motion")
    motion = table_to_motion(cat.read_table(art))
    bvh = motion_to_bvh(motion, units=units)
    write_bvh(bvh, output, precision=precision)
    written = units or resolve_units("auto", motion.skeleton.names)[0]
    out.print(f"wrote {output}: {motion.n_frames} frames, {motion.skeleton.n_joints} joints, "
              f"{motion.frame_rate:g} fps, units {written}")


@export_group.command("ply")
@click.argument("ref")
@click.option("--frame", type=click.IntRange(0), default=0, show_default=True, help="Index into the sequence.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="PLY file to write.")
@pass_ctx
def export_ply(ctx: Context, ref, frame, output):
    """Write one frame of volume-sequence REF as a PLY point cloud (voxel centres, metres).

    \b
    Example:
      pdbv export ply caps/kick.volumes.volumes --frame 5 -o kick5.ply
    """
    from pdbv.capture import VolumeSequence, occupied_points, point_cloud_ply

    from .codecs import codec

    cat = ctx.open()
    art = cat.get(ref)
    if art.kind != "volume-sequence":
        raise CatalogError(f"{art.ref} is a {art.kind}, not a volume-sequence")
    seq = VolumeSequence.from_arrays(codec(art.kind).decode(cat.get_bytes(art)))
    if frame >= len(seq.frames):
        raise click.BadParameter(f"the sequence has {len(seq.frames)} frames", param_hint="--frame")
    points = occupied_points(seq.occupancy[frame], seq.grid)
    with open(output, "wb") as f:
        f.write(point_cloud_ply(points))
    out.print(f"wrote {output}: {len(points)} points (frame {int(seq.frames[frame])}, voxel {seq.grid.voxel_size * 1000:.1f} mm)")


# -- runs ------------------------------------------------------------------------------------

@main.group("runs")
def runs_group():
    """Workflow runs recorded in the catalog."""


@runs_group.command("ls")
@click.option("--limit", type=click.IntRange(1), default=20, show_default=True)
@click.option("--workflow", help="Only runs of this workflow.")
@click.option("--dataset", "-d", help="Only runs over this dataset.")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def runs_ls(ctx: Context, limit, workflow, dataset, as_json):
    """List recent runs, newest first.

    A run recorded as running whose driving process is gone (killed, or its machine lost),
    or whose heartbeat (every 10 s) stopped over a minute ago, shows as `abandoned`: what
    it finished is committed, and running the same workflow again resumes from there.
    """
    runs = ctx.open().runs(limit=limit, workflow=workflow, dataset=dataset)
    if as_json:
        return _json(runs)
    _table(None, ["id", "workflow", "dataset", "status", "started", "tasks", "cached", "failed"],
           [[r["id"], r["workflow"], r["dataset"], r["status"], r["started"][:19], r["tasks"], r["cached"],
             r["failed"]] for r in runs])


@runs_group.command("show")
@click.argument("run_id", metavar="RUN_ID|last")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def runs_show(ctx: Context, run_id, as_json):
    """Show one run with its per-task records (time, cache hit, error) and the parameters
    each stage's tasks ran with (the workflow file's, with any --set applied).

    \b
    Examples:
      pdbv runs show 12
      pdbv runs show last          # the newest run
    """
    cat = ctx.open()
    if run_id == "last":
        newest = cat.runs(limit=1)
        if not newest:
            raise CatalogError(f"no runs in catalog {cat.root}")
        run_id = newest[0]["id"]
    elif not run_id.isdigit() or len(run_id) > 18:
        raise click.BadParameter(f"{run_id[:30]!r} is not a run id (a number, or 'last')", param_hint="RUN_ID")
    run = cat.run(int(run_id))
    if as_json:
        return _json(run)
    out.print(f"run {run['id']}: {run['workflow']} on {run['dataset']} - {run['status']} "
              f"({run['started'][:19]} -> {(run['ended'] or '')[:19]})")
    if run["parameters"]:
        out.print(f"parameters: {json.dumps(run['parameters'])}")
    if run["error"]:
        out.print(f"[red]error:[/red] {run['error']}", highlight=False)
    _table(None, ["stage", "member", "status", "cache hit", "seconds", "error"],
           [[t["stage"], t["member"] or "-", t["status"], "yes" if t["cache_hit"] else "",
             f"{t['seconds']:.3f}" if t["seconds"] is not None else "", (t["error"] or "")[:120]]
            for t in run["task_records"]])
    by_stage: dict[str, list] = {}
    for t in run["task_records"]:
        if t.get("parameters") is not None and t["parameters"] not in by_stage.setdefault(t["stage"], []):
            by_stage[t["stage"]].append(t["parameters"])
    if any(by_stage.values()):
        _table("parameters each stage's tasks ran with", ["stage", "parameters"],
               [[stage, json.dumps(p, sort_keys=True)] for stage, ps in by_stage.items() for p in ps])


# -- workflows -------------------------------------------------------------------------------

@main.group("workflows")
def workflows_group():
    """Bundled workflows and registered stage functions."""


@workflows_group.command("ls")
def workflows_ls():
    """List the bundled workflows."""
    from .spec import bundled_workflows, load_workflow

    rows = []
    for name, path in bundled_workflows().items():
        wf = load_workflow(path)
        rows.append([name, " -> ".join(wf.order), wf.description.strip()])
    _table(None, ["workflow", "stages", "description"], rows)


@workflows_group.command("stages")
def workflows_stages():
    """List the registered stage functions with their inputs, outputs and parameters."""
    import dataclasses

    from . import stages  # noqa: F401  (registers the built-in stages)
    from .registry import all_stages

    rows = []
    for name, d in all_stages().items():
        params = ", ".join(f"{f.name}={f.default!r}" if f.default is not dataclasses.MISSING else f.name
                           for f in (dataclasses.fields(d.params) if d.params else []))
        rows.append([name, ", ".join(f"{k}: {v}" for k, v in d.inputs.items()),
                     ", ".join(f"{k}: {v}" for k, v in d.outputs.items()), params, d.description])
    _table(None, ["stage", "inputs", "outputs", "parameters", "what it does"], rows)


# -- catalog ---------------------------------------------------------------------------------

@main.group("catalog")
def catalog_group():
    """Inspect and maintain the catalog: artifacts, versions, lineage, integrity, SQL."""


@catalog_group.command("init")
@click.option("--objects", metavar="URL", help="Object store (a path or fsspec URL such as s3://bucket/prefix).")
@pass_ctx
def catalog_init(ctx: Context, objects):
    """Create a catalog (at --catalog, $PDBV_CATALOG or ./.pdbv)."""
    cat = Catalog(ctx.location, objects=objects, create=True)
    out.print(f"catalog at {cat.root} (objects: {cat.objects_url})")


@catalog_group.command("datasets")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def catalog_datasets(ctx: Context, as_json):
    """List datasets with their artifact counts."""
    ds = ctx.open().datasets()
    if as_json:
        return _json(ds)
    _table(None, ["dataset", "artifacts", "created", "description"],
           [[d["name"], d["artifacts"], d["created"][:19], d["description"]] for d in ds])


def _parse_where(items) -> dict:
    where = {}
    for text in items:
        key, eq, value = text.partition("=")
        if not eq:
            raise click.BadParameter(f"expected KEY=VALUE, got {text!r}", param_hint="--where")
        from .documents import load_yaml

        try:
            parsed = load_yaml(value, f"--where {key.strip()}", max_bytes=4096) if value.strip() else ""
        except WorkflowError as exc:
            if "not valid YAML" not in str(exc):
                raise
            parsed = value
        if isinstance(parsed, (dict, list)):  # a filter compares with one value
            parsed = value
        where[key.strip()] = parsed
    return where


@catalog_group.command("ls")
@click.argument("dataset", required=False)
@click.option("--kind", help="Only artifacts of this kind (bvh, motion, features, table, report, ...).")
@click.option("--name", help="Only artifacts with this name.")
@click.option("--member", help="Only artifacts of this dataset member (clip).")
@click.option("--where", multiple=True, metavar="KEY=VALUE",
              help="Metadata filter (label=walk), or param.NAME=VALUE on parameters. Repeatable.")
@click.option("--all-versions", is_flag=True, help="Every version, not only the latest.")
@click.option("--limit", type=click.IntRange(1), help="At most this many rows.")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def catalog_ls(ctx: Context, dataset, kind, name, member, where, all_versions, limit, as_json):
    """List artifacts (latest versions), optionally of one DATASET and filtered.

    \b
    Examples:
      pdbv catalog ls cmu-sample --kind motion
      pdbv catalog ls --where label=walk --where style=happy
    """
    arts = ctx.open().ls(dataset, kind=kind, name=name, member=member, all_versions=all_versions,
                         where=_parse_where(where), limit=limit)
    if as_json:
        return _json([a.to_dict() for a in arts])
    _table(None, ["artifact", "kind", "size", "created", "producer"],
           [[a.ref, a.kind, _human_size(a.size), a.created[:19], a.producer or ""] for a in arts])


@catalog_group.command("show")
@click.argument("ref")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def catalog_show(ctx: Context, ref, as_json):
    """Show one artifact: metadata, parameters, digest, location, parents and tags."""
    cat = ctx.open()
    art = cat.get(ref)
    parents = cat.parents(art)
    tags = [t["tag"] for t in cat.tags(art.dataset, art.name) if t["version"] == art.version]
    if as_json:
        return _json(dict(**art.to_dict(), location=cat.location(art), tags=tags,
                          parents=[dict(ref=p.ref, role=r) for p, r in parents]))
    out.print(f"[bold]{art.ref}[/bold]  ({art.kind}, {art.media_type}, {_human_size(art.size)})")
    out.print(f"digest    sha256:{art.digest}")
    out.print(f"location  {cat.location(art)}")
    out.print(f"created   {art.created}" + (f" by run {art.run_id}" if art.run_id else ""))
    if art.producer:
        out.print(f"producer  {art.producer} (code {art.code_version})")
    if tags:
        out.print(f"tags      {', '.join(tags)}")
    for p, role in parents:
        out.print(f"parent    {p.ref} ({role})")
    if art.parameters:
        out.print("parameters " + json.dumps(art.parameters, sort_keys=True))
    if art.metadata:
        out.print("metadata  " + json.dumps(art.metadata, sort_keys=True, default=str), soft_wrap=True)


@catalog_group.command("log")
@click.argument("ref")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def catalog_log(ctx: Context, ref, as_json):
    """Every version of artifact REF (dataset/name), oldest first."""
    dataset, name, _ = parse_ref(ref)
    cat = ctx.open()
    arts = cat.log(dataset, name)
    tags: dict[int, list[str]] = {}
    for t in cat.tags(dataset, name):
        tags.setdefault(t["version"], []).append(t["tag"])
    if as_json:
        return _json([dict(**a.to_dict(), tags=tags.get(a.version, [])) for a in arts])
    _table(f"{dataset}/{name}", ["version", "created", "digest", "size", "run", "tags"],
           [[a.version, a.created[:19], a.digest[:12], _human_size(a.size), a.run_id or "",
             ", ".join(tags.get(a.version, []))] for a in arts])


@catalog_group.command("lineage")
@click.argument("ref")
@click.option("--down", is_flag=True, help="Descendants (what was made from REF) instead of ancestors.")
@click.option("--depth", type=click.IntRange(1), help="At most this many edges away.")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def catalog_lineage(ctx: Context, ref, down, depth, as_json):
    """What REF was made from (or, with --down, what was made from it), as a tree."""
    cat = ctx.open()
    art = cat.get(ref)
    edges = cat.lineage(art, direction="down" if down else "up", depth=depth)
    if as_json:
        return _json([dict(ref=e["artifact"].ref, role=e["role"], depth=e["depth"], via=e["via"]) for e in edges])
    from rich.tree import Tree

    tree = Tree(f"[bold]{art.ref}[/bold] ({art.kind})")
    nodes = {art.id: tree}
    for e in edges:
        parent = nodes.get(e["via"], tree)
        a = e["artifact"]
        nodes.setdefault(a.id, parent.add(f"{a.ref} ({a.kind}) [dim]as {e['role']}[/dim]"))
    out.print(tree)


@catalog_group.command("verify")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def catalog_verify(ctx: Context, as_json):
    """Rehash every object; report missing or corrupt ones (exit 1 if any)."""
    cat = ctx.open()
    report = cat.verify()
    if as_json:
        _json(dict(ok=report.ok, checked=report.checked, missing=report.missing, corrupt=report.corrupt,
                   temporaries=report.stale_temporaries))
    else:
        for m in report.missing:
            err.print(f"[red]missing[/red] {m['digest']} ({', '.join(m['artifacts'])})", highlight=False)
        for c in report.corrupt:
            err.print(f"[red]corrupt[/red] {c['digest']} ({', '.join(c['artifacts'])})", highlight=False)
        status = "ok" if report.ok else "PROBLEMS"
        out.print(f"verify {status}: {report.checked} object(s) checked, {len(report.missing)} missing, "
                  f"{len(report.corrupt)} corrupt; {len(report.stale_temporaries)} temporary file(s) "
                  "(removed by gc).")
    if not report.ok:
        sys.exit(EXIT_FAILED)


@catalog_group.command("gc")
@click.option("--apply", is_flag=True, help="Delete for real (default: a dry run listing what would go).")
@click.option("--grace", "grace_s", type=click.FloatRange(0), default=GC_GRACE_S, show_default=True,
              metavar="SECONDS", help="Keep unreferenced objects written or re-used this recently: they may "
              "belong to a commit in flight (an ingest or run still going).")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def catalog_gc(ctx: Context, apply, grace_s, as_json):
    """Remove objects no artifact references (dry run unless --apply); deletions are logged.

    Safe while ingests and runs are going: an object younger than --grace is never taken,
    and each deletion is re-checked under the catalog's write lock.
    """
    report = ctx.open().gc(dry_run=not apply, grace_s=grace_s)
    if as_json:
        return _json(dict(dry_run=report.dry_run, unreferenced=report.unreferenced, bytes=report.bytes,
                          temporaries=report.temporaries))
    verb = "would remove" if report.dry_run else "removed"
    out.print(f"gc {verb} {len(report.unreferenced)} unreferenced object(s) ({_human_size(report.bytes)}) and "
              f"{len(report.temporaries)} stale temporary file(s)." + (" Run with --apply to delete." if report.dry_run else ""))


@catalog_group.command("tag")
@click.argument("ref")
@click.argument("tag")
@click.option("--delete", is_flag=True, help="Remove TAG from the artifact instead.")
@pass_ctx
def catalog_tag(ctx: Context, ref, tag, delete):
    """Point TAG at artifact version REF (tags are the only mutable pointers).

    \b
    Example:
      pdbv catalog tag cmu-sample/summary@2 reviewed
      pdbv catalog show cmu-sample/summary@reviewed
    """
    cat = ctx.open()
    if delete:
        dataset, name, _ = parse_ref(ref)
        cat.untag(dataset, name, tag)
        out.print(f"removed tag {tag} from {dataset}/{name}")
    else:
        art = cat.tag(ref, tag)
        out.print(f"{art.dataset}/{art.name}@{tag} -> version {art.version}")


@catalog_group.command("query")
@click.argument("sql")
@click.option("--param", "params", multiple=True, metavar="VALUE", help="A value for a ? placeholder. Repeatable.")
@click.option("--all-versions", is_flag=True, help="Table views over every version, not only the latest.")
@click.option("--json", "as_json", is_flag=True, help="Rows as JSON.")
@click.option("--csv", "as_csv", is_flag=True, help="Rows as CSV.")
@click.option("--limit", type=click.IntRange(1), default=200, show_default=True, help="Rows to print (table output).")
@pass_ctx
def catalog_query(ctx: Context, sql, params, all_versions, as_json, as_csv, limit):
    """Run DuckDB SQL over the catalog: `artifacts` and one view per table kind.

    Views: `artifacts` (every version: dataset, name, version, kind, digest, member,
    parameters and metadata as JSON, latest), and a view per tabular artifact table
    (motion, features, motion_summary, ...) over the latest versions, with _dataset, _name,
    _version and _member columns. Queries are read-only: one SELECT (WITH, FROM, DESCRIBE,
    SUMMARIZE, EXPLAIN) statement, reading only the catalog's objects, each verified
    against its digest; COPY, CREATE, SET, ATTACH and the like are refused before they run.

    \b
    Examples:
      pdbv catalog query "SELECT kind, count(*) FROM artifacts GROUP BY kind"
      pdbv catalog query "SELECT clip, seconds, z_mean FROM motion_summary ORDER BY z_mean DESC"
      pdbv catalog query "SELECT name FROM artifacts WHERE metadata->>'label' = ?" --param walk
    """
    table = ctx.open().sql(sql, list(params), all_versions=all_versions)
    if as_json:
        return _json(table.to_pylist())
    if as_csv:
        import pyarrow.csv as pacsv

        buf = __import__("io").BytesIO()
        pacsv.write_csv(_flat_for_csv(table), buf)
        return click.echo(buf.getvalue().decode(), nl=False)
    rows = table.slice(0, limit).to_pylist()
    _table(None, table.column_names, [[_cell(r[c]) for c in table.column_names] for r in rows])
    if table.num_rows > limit:
        out.print(f"({table.num_rows} rows; {limit} shown: use --limit, --csv or --json)")


def _print_tracebacks(slots) -> None:
    """--debug: the traceback of each failed task, as it was raised on its dask worker."""
    for slot in slots:
        if getattr(slot, "traceback", None):
            err.print(f"--- traceback of {slot.label} (on its worker) ---", style="dim", highlight=False)
            err.print(slot.traceback, highlight=False, markup=False, soft_wrap=True)


def _flat_for_csv(table):
    """CSV has no lists or structs: such columns become JSON text, one value a cell."""
    import pyarrow as pa

    columns = []
    for column in table.columns:
        if pa.types.is_nested(column.type):
            column = pa.array([None if v is None else json.dumps(v, default=str) for v in column.to_pylist()],
                              type=pa.string())
        columns.append(column)
    return pa.table(columns, names=table.column_names)


def _cell(value):
    if isinstance(value, float):
        return f"{value:.6g}"
    return value


# -- vocabularies ----------------------------------------------------------------------------

@main.group("vocab")
def vocab_group():
    """Query derived behaviour vocabularies: primitives, transitions, meta levels, exports.

    \b
    SQL across all vocabularies works too (views primitives, exemplars, transitions,
    meta_levels, flowfields), for example:
      pdbv catalog query "SELECT _dataset, primitive, exemplars FROM primitives WHERE exemplars >= 10 AND c_ctn = 10"
      pdbv catalog query "SELECT to_primitive, probability FROM transitions WHERE level = 1 AND from_primitive = 5"
      pdbv catalog query "SELECT segmentation, count(*) FROM primitives GROUP BY 1"
    """


@vocab_group.command("ls")
@click.option("--dataset", "-d", help="Only this dataset.")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def vocab_ls(ctx: Context, dataset, as_json):
    """List vocabularies (latest versions)."""
    from .vocab import list_vocabularies

    rows = list_vocabularies(ctx.open(), dataset)
    if as_json:
        return _json(rows)
    _table(None, ["dataset", "vocabulary", "version", "primitives", "segmentation", "embedding", "created"],
           [[r["dataset"], r["name"], r["version"], r["primitives"], r["segmentation"], r["embedding"],
             r["created"][:19]] for r in rows])


@vocab_group.command("show")
@click.argument("dataset")
@click.option("--name", default="vocabulary", show_default=True, help="The stage that built it.")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def vocab_show(ctx: Context, dataset, name, as_json):
    """Summarize a dataset's vocabulary: primitives, meta levels, provenance, picture."""
    from .vocab import VocabularyRef

    v = VocabularyRef(ctx.open(), dataset, name)
    prims = v.primitives().to_pylist()
    meta = v.table("meta_levels").to_pylist()
    levels = sorted({m["level"] for m in meta})
    info = dict(dataset=dataset, vocabulary=name, primitives=len(prims),
                exemplars=sum(p["exemplars"] for p in prims),
                meta_levels={lv: len({m["behavior"] for m in meta if m["level"] == lv}) for lv in levels},
                provenance={k: v.metadata.get(k) for k in ("segmentation", "embedding_method", "n_neighbors", "c_ctn",
                                                           "c_atn", "c_sap")},
                report=v.report_location())
    if as_json:
        return _json(info)
    out.print(f"[bold]{dataset}/{name}[/bold]: {info['primitives']} primitives from {info['exemplars']} exemplars")
    for lv, n in info["meta_levels"].items():
        out.print(f"  meta level {lv}: {n} behaviour(s)")
    out.print("  derived with " + ", ".join(f"{k}={val}" for k, val in info["provenance"].items()))
    out.print(f"  picture: {info['report']}", soft_wrap=True)


@vocab_group.command("primitives")
@click.argument("dataset")
@click.option("--name", default="vocabulary", show_default=True)
@click.option("--min-exemplars", type=int, default=0, help="Only primitives with at least this many exemplars.")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def vocab_primitives(ctx: Context, dataset, name, min_exemplars, as_json):
    """List a vocabulary's primitives."""
    from .vocab import VocabularyRef

    rows = [r for r in VocabularyRef(ctx.open(), dataset, name).primitives().to_pylist() if r["exemplars"] >= min_exemplars]
    if as_json:
        return _json(rows)
    levels = sorted(k for k in (rows[0] if rows else {}) if k.startswith("level"))
    _table(None, ["primitive", "exemplars", "mean frames", "P(initial)", "support radius", *levels],
           [[r["primitive"], r["exemplars"], f"{r['mean_frames']:.1f}", f"{r['initial_probability']:.3f}",
             f"{r['support_radius']:.3g}", *[r[k] for k in levels]] for r in rows])


@vocab_group.command("transitions")
@click.argument("dataset")
@click.option("--name", default="vocabulary", show_default=True)
@click.option("--from", "from_primitive", type=int, help="Only transitions out of this primitive.")
@click.option("--level", type=int, default=1, show_default=True, help="1: between primitives; 2+: within meta behaviours.")
@click.option("--json", "as_json", is_flag=True)
@pass_ctx
def vocab_transitions(ctx: Context, dataset, name, from_primitive, level, as_json):
    """Transition counts and probabilities between primitives (which primitives follow which)."""
    from .vocab import VocabularyRef

    rows = [r for r in VocabularyRef(ctx.open(), dataset, name).transitions().to_pylist()
            if r["level"] == level and (from_primitive is None or r["from_primitive"] == from_primitive)]
    if as_json:
        return _json(rows)
    _table(None, ["level", "behaviour", "from", "to", "count", "probability"],
           [[r["level"], r["behavior"], r["from_primitive"], r["to_primitive"], r["count"], f"{r['probability']:.3f}"]
            for r in rows])


@vocab_group.command("export")
@click.argument("dataset")
@click.argument("primitive", type=int)
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False), help="Folder for the BVH files.")
@click.option("--name", default="vocabulary", show_default=True)
@click.option("--samples", type=click.IntRange(0), default=5, show_default=True, help="Sampled trajectories to write.")
@pass_ctx
def vocab_export(ctx: Context, dataset, primitive, output, name, samples):
    """Write a primitive's exemplars and sampled trajectories as BVH on the source skeleton."""
    from .vocab import VocabularyRef

    paths = VocabularyRef(ctx.open(), dataset, name).export_bvh(primitive, output, samples)
    out.print(f"wrote {len(paths)} BVH file(s) to {output}")
    for p in paths:
        out.print(f"  {p.name}")


# -- synthesize / classify -------------------------------------------------------------------

def _vocab_inputs(name: str) -> dict:
    return {t: f"dataset:vocabulary?name={name}.{t}" for t in ("primitives", "transitions", "flowfields")}


def _outputs(result, stage: str) -> dict:
    """This run's artifacts of ``stage`` by output name (cached ones too): not simply the
    latest versions, which an earlier run with other parameters may have written."""
    return {name: item.artifact for s in result.slots if s.stage == stage for name, item in s.outputs.items()}


def _run_one_stage(ctx: Context, doc: dict, dataset: str, scheduler, workers, title: str) -> dict:
    """Run a one-stage workflow document, print its summary, and return this run's artifacts
    of that stage by output name."""
    result = _run_doc(ctx, doc, dataset, scheduler, workers)
    _print_result(result, title)
    return _outputs(result, next(iter(doc["stages"])))


def _run_doc(ctx: Context, doc: dict, dataset: str, scheduler, workers):
    from .spec import parse_workflow

    return _execute(ctx, parse_workflow(doc, f"<pdbv {doc['name']}>"), dataset, scheduler=scheduler, workers=workers,
                    run_parameters={"workflow": doc})


@main.command("synthesize")
@click.argument("dataset")
@click.option("--frames", type=click.IntRange(1), default=1000, show_default=True)
@click.option("--method", type=click.Choice(["forward", "concatenation"]), default="forward", show_default=True,
              help="forward: flowfields with a random-walk arbitrator; concatenation: eagerly evaluated trajectories.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--validity", type=float, default=0.5, show_default=True, help="Concatenation: transition-validity distance (rad).")
@click.option("--max-jump", type=float, default=0.5, show_default=True, help="Forward: largest jump to a successor's start (rad).")
@click.option("--restart", is_flag=True, help="Forward: at a dead end begin a new performance instead of stopping.")
@click.option("--vocabulary", "vocab_name", default="vocabulary", show_default=True, help="The stage that built the vocabulary.")
@click.option("--name", "out_name", default=None,
              help="Name of the result (a workflow stage name). Default: what made it, "
                   "synthesis-METHOD-FRAMESf-seedSEED[-restart], so results of other settings (and the "
                   "feedback workflow's) never share a name.")
@click.option("--scheduler", metavar="ADDRESS")
@click.option("--workers", type=click.IntRange(1))
@pass_ctx
def synthesize_cmd(ctx: Context, dataset, frames, method, seed, validity, max_jump, restart, vocab_name, out_name,
                   scheduler, workers):
    """Synthesize a motion from DATASET's vocabulary (versioned, with lineage to the vocabulary).

    Exit status 0 when all --frames were made; 3 when a dead end stopped synthesis short
    (the shorter result is still stored, and printed with its exact reference); 1 on errors.

    \b
    Examples:
      pdbv synthesize cmu-131 --frames 2000
      pdbv synthesize cmu-131 --method concatenation --seed 3
      pdbv export bvh cmu-131/synthesis-forward-2000f-seed0.motion -o synth.bvh
    """
    out_name = out_name or f"synthesis-{method}-{frames}f-seed{seed}" + ("-restart" if restart else "")
    doc = {"name": "synthesize", "stages": {out_name: {
        "stage": "synthesize_motion", "inputs": {**_vocab_inputs(vocab_name), "motions": "dataset:motion"},
        "params": {"method": method, "frames": frames, "seed": seed, "validity": validity, "max_jump": max_jump,
                   "restart": restart}}}}
    produced = _run_one_stage(ctx, doc, dataset, scheduler, workers, "synthesize")
    cat = ctx.open()
    art = produced["motion"]
    m = art.metadata
    out.print(f"{art.ref}: {m['frames']} of {m['requested_frames']} frames ({m['frames'] / m['frame_rate']:.1f} s at "
              f"{m['frame_rate']:g} fps), {m['switches']} primitive(s) in sequence, jerk p95 {m['jerk']['p95']:.3g} rad/s^3 "
              "(of the joint-angle vector)", highlight=False)
    if m.get("restarts"):
        out.print(f"{m['restarts']} dead end(s), each followed by a new performance; first: "
                  f"{m['first_dead_ends'][0]['reason']}", highlight=False)
    if m.get("dead_end"):
        d = m["dead_end"]
        out.print(f"[yellow]dead end[/yellow] at frame {d['frame']} (primitive {d['primitive']}): {d['reason']}",
                  highlight=False)
    out.print(f"picture: {cat.location(produced['report'])}", soft_wrap=True)
    if m["frames"] < m["requested_frames"]:
        err.print(f"[yellow]pdbv: stopped short:[/yellow] {m['frames']} of the {m['requested_frames']} frames asked for "
                  "(use --restart to begin a new performance at a dead end)", highlight=False)
        sys.exit(EXIT_SHORT)


@main.command("classify")
@click.argument("dataset")
@click.argument("motion")
@click.option("--interval", type=click.IntRange(1), default=10, show_default=True, help="Decision interval, frames.")
@click.option("--horizon", type=click.IntRange(1), default=10, show_default=True, help="Prediction horizon, frames.")
@click.option("--space", type=click.Choice(["hands", "joints"]), default="hands", show_default=True,
              help="Match predicted and observed hand positions (the seed's), or joint angles.")
@click.option("--vocabulary", "vocab_name", default="vocabulary", show_default=True)
@click.option("--scheduler", metavar="ADDRESS")
@click.option("--workers", type=click.IntRange(1))
@pass_ctx
def classify_cmd(ctx: Context, dataset, motion, interval, horizon, space, vocab_name, scheduler, workers):
    """Classify and encode MOTION (an artifact name in DATASET, e.g. 131_02.motion) with the vocabulary.

    Prints the controller string (the winning primitives with repeats merged) and the
    end-effector error of the encoded trajectory; the encoding, the encoded motion and a
    picture are stored with lineage.

    \b
    Example:
      pdbv classify cmu-131 131_02.motion --interval 10 --horizon 10
    """
    from pdbv.catalog import validate_name

    validate_name(motion, "artifact")
    member = motion.rsplit(".", 1)[0]
    stage_name = f"classify-{member}".replace(".", "-")
    doc = {"name": "classify", "stages": {stage_name: {
        "stage": "classify_motion",
        "inputs": {"primitives": f"dataset:vocabulary?name={vocab_name}.primitives",
                   "flowfields": f"dataset:vocabulary?name={vocab_name}.flowfields",
                   "exemplars": f"dataset:vocabulary?name={vocab_name}.exemplars",
                   "motion": f"dataset:motion?name={motion}", "motions": "dataset:motion"},
        "for_each": "motion",
        "params": {"interval": interval, "horizon": horizon, "space": space}}}}
    produced = _run_one_stage(ctx, doc, dataset, scheduler, workers, "classify")
    cat = ctx.open()
    art = produced["encoding"]
    m = art.metadata
    error = m["end_effector_error_cm"]
    predicted = m["intervals"] - m["unknown_intervals"]
    out.print(f"controller: {m['controller'] if m['controller'] else 'n/a (no interval was predicted)'}",
              highlight=False)
    out.print(f"predicted {predicted} of {m['intervals']} interval(s); end-effector error over them "
              + (f"{error:.1f} cm" if error is not None else "n/a"), highlight=False)
    for w in m.get("winners", [])[:8]:
        labels = ", ".join(f"{k} {v}" for k, v in w["labels"].items()) or "no labelled exemplars"
        behaviour = f", level-{w['behaviour_level']} behaviour {w['behaviour']}" if w.get("behaviour") is not None else ""
        out.print(f"  primitive {w['primitive']}: won {w['intervals']} interval(s){behaviour}; exemplars: {labels}",
                  highlight=False)
    if m.get("label"):
        votes = ", ".join(f"{k} {v:g}" for k, v in m["label_votes"].items())
        out.print(f"activity: {m['label']} (votes by intervals won: {votes})", highlight=False)
    elif predicted:
        out.print("activity: n/a (the vocabulary's takes carry no labels: ingest them with a MANIFEST.tsv)",
                  highlight=False)
    out.print(f"picture: {cat.location(produced['report'])}", soft_wrap=True)


@main.command("imitate")
@click.argument("ref")
@click.option("--mode", type=click.Choice(["replay", "pinned", "free"]), default="pinned", show_default=True,
              help="replay: kinematics; pinned: torso pinned, stable PD; free: floating base.")
@click.option("--assist", type=float, default=0.0, show_default=True, help="Free mode: root-assist force cap (N).")
@click.option("--filmstrip", type=click.IntRange(0), default=6, show_default=True, help="Frames in the filmstrip PNG.")
@click.option("--scheduler", metavar="ADDRESS")
@click.option("--workers", type=click.IntRange(1))
@pass_ctx
def imitate_cmd(ctx: Context, ref, mode, assist, filmstrip, scheduler, workers):
    """Track motion REF (dataset/name) with the pybullet DeepMimic humanoid, headless.

    Stores the rollout (per-frame link poses and joint errors, Parquet), the performed
    motion (BVH-exportable), an MCAP of foxglove.FrameTransform messages per link (opens in
    Foxglove) and a filmstrip PNG, with lineage to REF. DeepMimic clips are tracked as they
    are; CMU, Bandai Namco and IClone motions are retargeted to the humanoid first (the
    retargeting's joint-position error, foot heights and sliding are in the metadata).

    \b
    Examples:
      pdbv imitate clips/humanoid3d_walk.motion --mode pinned
      pdbv imitate cmu-131/131_01.motion --mode free --assist 300
    """
    dataset, name, _ = parse_ref(ref)
    art = ctx.open().get(ref)
    stage_name = _imitate_stage(art, mode, assist)
    doc = {"name": "imitate", "stages": {stage_name: {
        "stage": "imitate_motion", "for_each": "motion", "inputs": {"motion": f"dataset:{art.kind}?name={art.name}"},
        "params": {"mode": mode, "root_assist": assist, "filmstrip_frames": filmstrip}}}}
    produced = _run_one_stage(ctx, doc, dataset, scheduler, workers, "imitate")
    cat = ctx.open()
    out_art = produced["rollout"]
    m = out_art.metadata
    out.print(f"{mode}: mean joint error {m['mean_joint_error_rad']:.3f} rad (max {m['max_joint_error_rad']:.2f}), "
              f"end effectors {m['mean_end_effector_error_m'] * 100:.1f} cm, root {m['root_error_m'] * 100:.1f} cm, "
              f"{m['real_time_factor']:.0f}x real time"
              + (f", fell at {m['time_to_fall_s']:.2f} s" if m.get("time_to_fall_s") is not None else "")
              + (f", assist up to {m['max_assist_force_n']:.0f} N" if m.get("max_assist_force_n") else ""),
              highlight=False)
    if "retarget_leg_joint_error_mean_m" in m:
        out.print(f"retargeted: leg joints {m['retarget_leg_joint_error_mean_m'] * 100:.1f} cm from the scaled source, "
                  f"arms {m['retarget_arm_joint_error_mean_m'] * 100:.1f} cm; ankle heights p5/p50/p95 "
                  f"{m['retarget_foot_height_p5_m']:.3f}/{m['retarget_foot_height_p50_m']:.3f}/"
                  f"{m['retarget_foot_height_p95_m']:.3f} m; foot sliding {m['retarget_foot_sliding_m_per_s']:.3f} m/s",
                  highlight=False)
    for kind in ("mcap", "filmstrip", "tracked"):
        a = produced[kind]
        out.print(f"  {kind}: {a.ref}  {cat.location(a)}", soft_wrap=True, highlight=False)


def _imitate_stage(art, mode: str, assist: float) -> str:
    """The stage (so the artifact) name of an imitation: what made it. Imitating a take and
    its captured motion, or free mode with and without assist, never share a name."""
    name = f"imitate-{mode}"
    if mode == "free" and assist:
        name += f"-assist{assist:g}N"
    member = art.member or art.name.rsplit(".", 1)[0]
    what = art.name[len(member) + 1:] if art.name.startswith(member + ".") else art.name
    if what not in ("motion", ""):  # a derived motion of the member: member.captured, member.tracked
        name += "-of-" + what
    return sanitize_name(name.replace(".", "-"))


# -- capture ---------------------------------------------------------------------------------

@main.group("capture")
def capture_group():
    """Multi-camera capture sessions: build them, or film synthetic ones with ground truth.

    \b
    Real sessions are MCAP files (format in the README; `pdbv capture pack` makes one from
    image folders and OpenCV calibrations) ingested with `pdbv ingest SESSION.mcap -d
    DATASET`; `pdbv run capture -d DATASET` then takes every session of the dataset from
    silhouettes and carving (a volume-sequence) to skeleton curves and a captured motion
    (DATASET/SESSION.captured, BVH-exportable, imitable).
    """


@capture_group.command("pack")
@click.option("--camera", "cameras", multiple=True, required=True, metavar="NAME=CALIB.yaml:IMAGES_DIR",
              help="A camera: its OpenCV calibration (cv2.FileStorage YAML/JSON) and a folder of its frames.")
@click.option("--background", "backgrounds", multiple=True, metavar="NAME=DIR",
              help="A folder of a camera's background frames (no subject); every camera needs one.")
@click.option("--frame-rate", type=float, required=True, help="Frames per second of the image sequences.")
@click.option("--subject", default="", help="Session metadata: who was captured.")
@click.option("--rig", default="", help="Session metadata: the camera rig.")
@click.option("--format", "image_format", type=click.Choice(["png", "jpeg"]), default="png", show_default=True)
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False))
def capture_pack(cameras, backgrounds, frame_rate, subject, rig, image_format, output):
    """Pack per-camera image folders and OpenCV calibrations into a capture-session MCAP.

    Frames are the folders' PNG/JPEG files in name order, the k-th of every camera at time
    k / FRAME_RATE. Each calibration gives K, distortion and image size, and the camera's
    pose from rvec/tvec (as cv2.calibrateCamera or cv2.solvePnP return them: rig to camera).

    \b
    Example:
      pdbv capture pack --camera left=left.yaml:left/ --camera right=right.yaml:right/ \\
          --background left=bg/left --background right=bg/right --frame-rate 30 -o take1.mcap
      pdbv ingest take1.mcap -d studio
    """
    from pathlib import Path

    import cv2

    from pdbv.ingest import calibration_from_opencv, write_session

    def images_in(folder: Path) -> list[Path]:
        files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        if not files:
            raise click.BadParameter(f"{folder}: no .png/.jpg images", param_hint="--camera/--background")
        return files

    def read_image(path: Path):
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise click.BadParameter(f"{path}: OpenCV cannot read this image")
        return img[:, :, ::-1]

    cams, folders = [], {}
    for text in cameras:
        name, eq, rest = text.partition("=")
        calib, colon, folder = rest.rpartition(":")
        if not eq or not colon or not name:
            raise click.BadParameter(f"expected NAME=CALIB.yaml:IMAGES_DIR, got {text!r}", param_hint="--camera")
        cams.append(calibration_from_opencv(Path(calib).read_text(), name, source=calib))
        folders[name] = images_in(Path(folder))
    bg = {}
    for text in backgrounds:
        name, eq, folder = text.partition("=")
        if name not in folders:
            raise click.BadParameter(f"{text!r}: no camera {name!r}", param_hint="--background")
        bg[name] = [read_image(p) for p in images_in(Path(folder))]
    counts = {n: len(f) for n, f in folders.items()}
    n_frames = min(counts.values())
    if len(set(counts.values())) > 1:
        err.print(f"cameras have {counts} frames: packing the first {n_frames} of each", highlight=False)

    def frames():
        for k in range(n_frames):
            yield int(round(k * 1e9 / frame_rate)), {n: read_image(f[k]) for n, f in folders.items()}

    data = write_session(cams, frames(), bg, {"subject": subject, "rig": rig, "frame_rate": f"{frame_rate:g}",
                                              "units": "m"}, image_format=image_format)
    with open(output, "wb") as f:
        f.write(data)
    out.print(f"wrote {output}: {len(cams)} cameras, {n_frames} frames, {_human_size(len(data))}")


@capture_group.command("synth")
@click.argument("ref")
@click.option("--cameras", "n_cameras", type=click.IntRange(2, 64), default=8, show_default=True)
@click.option("--size", default="640x480", show_default=True, help="Image size WIDTHxHEIGHT.")
@click.option("--start", type=click.IntRange(0), default=0, show_default=True, help="First frame of the motion.")
@click.option("--frames", type=click.IntRange(0), default=30, show_default=True, help="Frames to film (0: all).")
@click.option("--step", type=click.IntRange(1), default=1, show_default=True, help="Take every STEP-th frame.")
@click.option("--format", "image_format", type=click.Choice(["jpeg", "png", "raw"]), default="jpeg", show_default=True)
@click.option("--no-distortion", is_flag=True, help="Ideal pinhole lenses (default: mild barrel distortion).")
# The rig's own defaults apply when these are not given (the CLI does not import capture).
@click.option("--distance", type=click.FloatRange(0.5, 20.0), show_default="3.0",
              help="Metres from the subject's centre to every camera.")
@click.option("--height", "camera_height", type=click.FloatRange(0.0, 20.0), show_default="2.5",
              help="Metres above the floor of every camera.")
@click.option("--even-spacing", is_flag=True,
              help="Cameras every 360/N degrees (facing each other in pairs) instead of on N distinct lines of sight.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("-o", "--output", type=click.Path(dir_okay=False), help="Also write the session MCAP here.")
@click.option("--scheduler", metavar="ADDRESS")
@click.option("--workers", type=click.IntRange(1))
@pass_ctx
def capture_synth(ctx: Context, ref, n_cameras, size, start, frames, step, image_format, no_distortion, distance,
                  camera_height, even_spacing, seed, output, scheduler, workers):
    """Film motion REF (dataset/name) with a synthetic rig into a capture session.

    A body of tapered capsules along the bones (adult limb girths) is ray-cast (open3d)
    into calibrated cameras around the subject, each on its own line of sight, over a
    textured backdrop with sensor noise. Stored in REF's dataset, with lineage: the session
    (capture-session MCAP), its calibration, and the ground truth (joint positions per
    frame, occupancy on the default carving grid).

    \b
    Examples:
      pdbv capture synth cmu-sample/131_01.motion --frames 30 -o walk.mcap
      pdbv run capture -d cmu-sample
    """
    try:
        width, height = (int(x) for x in size.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected WIDTHxHEIGHT, got {size!r}", param_hint="--size") from None
    dataset, _, _ = parse_ref(ref)
    art = ctx.open().get(ref)
    if art.kind != "motion":
        raise CatalogError(f"{art.ref} is a {art.kind}, not a motion")
    params = {"n_cameras": n_cameras, "width": width, "height": height, "start": start, "frames": frames, "step": step,
              "image_format": image_format, "seed": seed, "distinct_lines": not even_spacing}
    if distance is not None:
        params["distance"] = distance
    if camera_height is not None:
        params["camera_height"] = params["high_camera_height"] = camera_height
    if no_distortion:
        params["distortion"] = [0.0] * 5
    doc = {"name": "capture-synth", "stages": {"synth": {
        "stage": "render_capture_session", "for_each": "motion",
        "inputs": {"motion": f"dataset:motion?name={art.name}"}, "params": params}}}
    produced = _run_one_stage(ctx, doc, dataset, scheduler, workers, "capture synth")
    cat = ctx.open()
    session = produced["session"]
    m = session.metadata
    out.print(f"session {session.ref}: {len(m['cameras'])} cameras, {m['frames']} frames at {m['frame_rate']:g} fps, "
              f"{_human_size(session.size)}", highlight=False)
    for name in ("calibration", "truth_joints", "truth_volumes"):
        out.print(f"  {name}: {produced[name].ref}", highlight=False)
    if output:
        with open(output, "wb") as f:
            f.write(cat.get_bytes(session))
        out.print(f"wrote {output}")


# -- demo ------------------------------------------------------------------------------------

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
    carving, skeleton curves, a kinematic model and its motion). Uses the catalog at
    --catalog / $PDBV_CATALOG if given, else ./pdbv-demo (created fresh). Running it again
    computes nothing and says so: every task is a cache hit.
    """
    import time

    from pdbv.ingest.samples import SAMPLES_DIR, sample_paths

    from .ingest import ingest_paths
    from .progress import RunProgress
    from .vocab import VocabularyRef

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
    client = _demo_client(scheduler, workers)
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
            results[workflow] = _run_on(ctx, workflow, dataset, client)
            _print_result(results[workflow], workflow)
            timings[f"{workflow} on {dataset}"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        _demo_capture(ctx, cat, [p for p in files if p.stem == CAPTURE_DEMO["take"]], client)
        timings[f"capture on {CAPTURE_DATASET}"] = time.perf_counter() - t0
    finally:
        client.close()
        cluster = getattr(client, "_pdbv_cluster", None)
        if cluster is not None:
            cluster.close()
    summary = cat.sql("SELECT clip, frames, frame_rate AS fps, round(seconds, 2) AS seconds, dofs, "
                      "round(z_mean, 2) AS z_mean FROM motion_summary WHERE _dataset = ? ORDER BY clip", [DEMO_DATASET])
    _table("motion_summary (DuckDB over the catalog)", summary.column_names,
           [[_cell(v) for v in r.values()] for r in summary.to_pylist()])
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
    out.print(f"\n[bold]capture of {CAPTURE_DATASET}[/bold]: a synthetic 8-camera session of {take} carved and "
              f"reduced to skeleton curves ({leaves.median():.0f} leaves per frame in the median), then a "
              f"{captured.metadata['joints']}-joint model and its motion ({captured.ref}, BVH-exportable)")
    out.print("pictures:")
    for ref in (f"{DEMO_DATASET}/report", f"{VOCAB_DATASET}/groups.report", f"{VOCAB_DATASET}/vocabulary.report",
                f"{CAPTURE_DATASET}/{take}.volumes.silhouettes_report", curve_report):
        out.print(f"  {ref}: {cat.location(ref)}", soft_wrap=True, highlight=False)
    prefix = "pdbv" if ctx.catalog_location is None else f"pdbv --catalog {ctx.location}"
    out.print("\nqueries to try:")
    for cmd in (f"{prefix} vocab primitives {VOCAB_DATASET} --min-exemplars 2",
                f"{prefix} catalog query \"SELECT to_primitive, probability FROM transitions WHERE level = 1 "
                f"AND from_primitive = 0 ORDER BY probability DESC\"",
                f"{prefix} catalog query \"SELECT segmentation, count(*) AS primitives FROM primitives GROUP BY 1\"",
                f"{prefix} vocab export {VOCAB_DATASET} 0 -o primitive0"):
        out.print(f"  {cmd}", highlight=False, soft_wrap=True)
    total = time.perf_counter() - t_start
    out.print("\ntimings: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()) + f"; total {total:.1f} s")


def _demo_client(scheduler: str | None, workers: int | None):
    """One dask client for the whole demo (a cluster started once, not per run)."""
    from distributed import Client

    from .runner import local_client

    if scheduler:
        return Client(scheduler, timeout="20s")
    client = local_client(workers)
    client._pdbv_cluster = client.cluster
    return client


def _demo_capture(ctx: Context, cat, files, client) -> None:
    """Film a bundled take with a small synthetic rig and run the capture workflow on it."""
    from .ingest import ingest_paths
    from .progress import RunProgress
    from .spec import parse_workflow

    with RunProgress(len(files), f"ingest into {CAPTURE_DATASET}") as progress:
        ingest_paths(cat, files, CAPTURE_DATASET, progress=progress, client=client)
    doc = {"name": "capture-synth", "stages": {"synth": {
        "stage": "render_capture_session", "for_each": "motion",
        "inputs": {"motion": f"dataset:motion?name={CAPTURE_DEMO['take']}.motion"}, "params": CAPTURE_DEMO["synth"]}}}
    _print_result(_run_on(ctx, parse_workflow(doc, "<pdbv demo: capture synth>"), CAPTURE_DATASET, client),
                  "capture synth")
    _print_result(_run_on(ctx, "capture", CAPTURE_DATASET, client, CAPTURE_DEMO["capture"]), "capture")


def _run_on(ctx: Context, workflow, dataset: str, client, overrides=()):
    from .spec import load_workflow

    wf = load_workflow(workflow, overrides) if isinstance(workflow, str) else workflow
    return _execute(ctx, wf, dataset, client=client,
                    run_parameters={"workflow_file": wf.path, "overrides": list(overrides)})


def entry() -> None:
    """The `pdbv` console script: ``main``, then an exit that skips interpreter teardown.

    A command that had finished and printed its output still died with SIGABRT
    ("terminate called without an active exception") in about one of a few hundred runs:
    a native thread pool (pyarrow's) torn down during interpreter shutdown. Everything a
    command writes is committed or closed before it returns, so nothing needs that teardown.
    """
    try:
        main(standalone_mode=True)
        code = 0
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
