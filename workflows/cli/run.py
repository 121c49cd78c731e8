"""`pdbv run`, `pdbv runs` and `pdbv workflows`: running workflows and what runs recorded."""

from __future__ import annotations

import json
import sys

import click

from pdbv.catalog import CatalogError

from ..errors import RunFailed
from ..runner import WORKER_TIMEOUT_S
from .main import EXIT_FAILED, Context, main, pass_ctx
from .render import (
    data_options,
    err,
    out,
    print_data,
    print_result,
    print_table,
    print_tracebacks,
)


def execute(ctx: Context, wf, dataset: str, *, run_parameters: dict, client=None, scheduler=None, workers=None,
             keep_going: bool = False, worker_timeout: float = WORKER_TIMEOUT_S, dry_run: bool = False):
    """The one way the CLI runs a workflow: a Runner on the catalog, with a progress bar, on
    ``client`` (the demo's shared cluster), an existing ``scheduler``, or a local cluster."""
    from ..progress import RunProgress
    from ..runner import Runner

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


def run_named(ctx: Context, workflow: str, dataset: str, *, overrides=(), params=None, inputs=None, rename=None,
              preset: str | None = None, **options):
    """Load a workflow (a bundled name or a file) with its edits (see ``spec.load_workflow``)
    and :func:`execute` it; the run records what was asked for."""
    from ..spec import load_workflow

    wf = load_workflow(workflow, overrides, params=params, inputs=inputs, rename=rename, preset=preset)
    asked = {"workflow_file": wf.path, "overrides": list(overrides)}
    asked.update({k: v for k, v in (("params", params), ("inputs", inputs), ("rename", rename), ("preset", preset))
                  if v})
    return execute(ctx, wf, dataset, run_parameters=asked, **options)


def stage_outputs(result, stage: str) -> dict:
    """This run's artifacts of ``stage`` by output name (cached ones too): not simply the
    latest versions, which an earlier run with other parameters may have written."""
    return {name: item.artifact for s in result.slots if s.stage == stage for name, item in s.outputs.items()}


def run_one_stage(ctx: Context, workflow: str, dataset: str, stage: str, *, name: str | None = None, params=None,
                  inputs=None, title: str, show: bool = True, **options) -> dict:
    """Run a bundled one-stage workflow with ``stage``'s parameters and inputs set and the
    stage renamed to ``name`` (what made the result), print the run's summary, and return
    its artifacts by output name (``show=False``: no summary, for --json)."""
    name = name or stage
    result = run_named(ctx, workflow, dataset, params={stage: params} if params else None,
                       inputs={stage: inputs} if inputs else None,
                       rename={stage: name} if name != stage else None, **options)
    if show:
        print_result(result, title)
    return stage_outputs(result, name)


class StageDefault:
    """The default of registered stages' parameters (the library's; see ``registry.library_default``),
    read when called: ``params`` in order, put into ``fmt`` (one ``{}`` per parameter)."""

    def __init__(self, stage: str, *params: str, fmt: str | None = None):
        self.stage, self.params, self.fmt = stage, params, fmt

    def __call__(self):
        from .. import stages  # noqa: F401  (registers the built-in stages)
        from ..registry import get_stage

        defaults = get_stage(self.stage).params()
        values = [getattr(defaults, p) for p in self.params]
        return self.fmt.format(*values) if self.fmt is not None else values[0]

    def __str__(self) -> str:
        return str(self())


def stage_default(stage: str, *params: str, fmt: str | None = None) -> StageDefault:
    """What a command option shows and leaves in place when not given: a stage's parameter
    default. Click calls it when the command runs and prints it in that command's ``--help``,
    so the stages are imported then, not when the command line is built (`pdbv catalog ls`
    loads no stage's libraries)."""
    return StageDefault(stage, *params, fmt=fmt)


@main.command("run")
@click.argument("workflow")
@click.option("--dataset", "-d", required=True, help="Dataset to run over.")
@click.option("--set", "overrides", multiple=True, metavar="STAGE.PARAM=VALUE",
              help="Override a stage parameter (value read as YAML: 3, 0.5, true, [a, b]). Repeatable.")
@click.option("--preset", metavar="NAME",
              help="A bundled parameter preset for every stage it names (`seed`: the dissertation's exact "
                   "configuration); --set still wins.")
@click.option("--scheduler", metavar="ADDRESS", help="Run on an existing dask cluster (tcp://host:8786).")
@click.option("--worker-timeout", type=click.FloatRange(0), default=WORKER_TIMEOUT_S, show_default=True,
              metavar="SECONDS", help="With --scheduler: how long to wait for a first worker to join a "
              "cluster that has none before giving up.")
@click.option("--workers", type=click.IntRange(1), help="Worker processes of the local cluster (default: one per core).")
@click.option("--dry-run", is_flag=True, help="Print the plan (what would run, what is cached) and stop.")
@click.option("--keep-going", is_flag=True, help="Run every task that does not depend on a failed one.")
@data_options(json_help="Print the result as JSON.")
@pass_ctx
def run_cmd(ctx: Context, workflow, dataset, overrides, preset, scheduler, worker_timeout, workers, dry_run,
            keep_going, fmt):
    """Run WORKFLOW (a bundled name such as `demo`, or a .yaml/.toml file) over a dataset.

    Tasks whose stage, code, parameters and inputs are unchanged since a finished run are
    cache hits and do not run; changing one parameter reruns only what depends on it.
    Without --scheduler a local dask cluster is started (only if a task must run).

    \b
    Examples:
      pdbv run demo --dataset cmu-sample
      pdbv run demo -d cmu-sample --set summary.lowpass_hz=2.0 --dry-run
      pdbv run pdbv -d gestures --preset seed
      pdbv run my-flow.yaml -d mocap --scheduler tcp://10.0.0.5:8786
    """
    try:
        result = run_named(ctx, workflow, dataset, overrides=overrides, preset=preset, scheduler=scheduler,
                           workers=workers, dry_run=dry_run, keep_going=keep_going, worker_timeout=worker_timeout)
    except RunFailed as exc:
        if ctx.debug:
            print_tracebacks(exc.failures)
        err.print(f"[bold red]pdbv: run {exc.run_id} failed:[/bold red] {exc}", highlight=False)
        err.print(f"(what finished is committed; fix the cause and rerun to resume; details: pdbv runs show {exc.run_id})",
                  style="dim")
        sys.exit(EXIT_FAILED)
    if fmt:
        print_data(fmt, dict(run_id=result.run_id, status=result.status, ran=result.ran, cached=result.cached,
                   tasks=[dict(stage=s.stage, member=s.member, status=s.status, seconds=s.seconds,
                               error=s.error, task_key=s.key,
                               outputs={k: (v.artifact.ref if v.artifact else None) for k, v in s.outputs.items()})
                          for s in result.slots]))
    else:
        print_result(result, workflow)
    if result.failed:
        sys.exit(EXIT_FAILED)

@main.group("runs")
def runs_group():
    """Workflow runs recorded in the catalog."""


@runs_group.command("ls")
@click.option("--limit", type=click.IntRange(1), default=20, show_default=True)
@click.option("--workflow", help="Only runs of this workflow.")
@click.option("--dataset", "-d", help="Only runs over this dataset.")
@data_options()
@pass_ctx
def runs_ls(ctx: Context, limit, workflow, dataset, fmt):
    """List recent runs, newest first.

    A run recorded as running whose driving process is gone (killed, or its machine lost),
    or whose heartbeat (every 10 s) stopped over a minute ago, shows as `abandoned`: what
    it finished is committed, and running the same workflow again resumes from there.
    """
    runs = ctx.open().runs(limit=limit, workflow=workflow, dataset=dataset)
    if fmt:
        return print_data(fmt, runs)
    print_table(None, ["id", "workflow", "dataset", "status", "started", "tasks", "cached", "failed"],
           [[r["id"], r["workflow"], r["dataset"], r["status"], r["started"][:19], r["tasks"], r["cached"],
             r["failed"]] for r in runs])


@runs_group.command("show")
@click.argument("run_id", metavar="RUN_ID|last")
@data_options()
@pass_ctx
def runs_show(ctx: Context, run_id, fmt):
    """Show one run with its per-task records (time, cache hit, the dask worker that ran
    it, error) and the parameters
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
    if fmt:
        return print_data(fmt, run)
    out.print(f"run {run['id']}: {run['workflow']} on {run['dataset']} - {run['status']} "
              f"({run['started'][:19]} -> {(run['ended'] or '')[:19]})")
    if run["parameters"]:
        out.print(f"parameters: {json.dumps(run['parameters'])}")
    if run["error"]:
        out.print(f"[red]error:[/red] {run['error']}", highlight=False)
    print_table(None, ["stage", "member", "status", "cache hit", "seconds", "worker", "error"],
           [[t["stage"], t["member"] or "-", t["status"], "yes" if t["cache_hit"] else "",
             f"{t['seconds']:.3f}" if t["seconds"] is not None else "", t["worker"] or "",
             (t["error"] or "")[:120]]
            for t in run["task_records"]])
    by_stage: dict[str, list] = {}
    for t in run["task_records"]:
        if t.get("parameters") is not None and t["parameters"] not in by_stage.setdefault(t["stage"], []):
            by_stage[t["stage"]].append(t["parameters"])
    if any(by_stage.values()):
        print_table("parameters each stage's tasks ran with", ["stage", "parameters"],
               [[stage, json.dumps(p, sort_keys=True)] for stage, ps in by_stage.items() for p in ps])

@main.group("workflows")
def workflows_group():
    """Bundled workflows and registered stage functions."""


@workflows_group.command("ls")
@data_options(json_help="One object per workflow.")
def workflows_ls(fmt):
    """List the bundled workflows."""
    from ..spec import bundled_workflows, load_workflow

    listed = []
    for name, path in bundled_workflows().items():
        wf = load_workflow(path)
        listed.append({"workflow": name, "stages": list(wf.order), "description": wf.description.strip()})
    if fmt:
        return print_data(fmt, listed)
    print_table(None, ["workflow", "stages", "description"],
                [[w["workflow"], " -> ".join(w["stages"]), w["description"]] for w in listed])


def _field_default(f):
    """A parameter field's default value (a factory's product; None when it has none)."""
    import dataclasses

    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else None


@workflows_group.command("stages")
@data_options(json_help="One object per stage, parameters with their defaults.")
def workflows_stages(fmt):
    """List the registered stage functions with their inputs, outputs and parameters."""
    import dataclasses

    from .. import stages  # noqa: F401  (registers the built-in stages)
    from ..registry import all_stages

    listed = []
    for name, d in all_stages().items():
        fields = dataclasses.fields(d.params) if d.params else []
        listed.append({"stage": name, "inputs": dict(d.inputs), "outputs": dict(d.outputs),
                       "parameters": {f.name: _field_default(f) for f in fields},
                       "description": d.description})
    if fmt:
        return print_data(fmt, listed)
    rows = [[s["stage"], ", ".join(f"{k}: {v}" for k, v in s["inputs"].items()),
             ", ".join(f"{k}: {v}" for k, v in s["outputs"].items()),
             ", ".join(f"{k}={v!r}" for k, v in s["parameters"].items()), s["description"]] for s in listed]
    print_table(None, ["stage", "inputs", "outputs", "parameters", "what it does"], rows)
