"""`pdbv view`: artifacts in the Rerun viewer, or as a Rerun recording (.rrd) to open later."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import click

from pdbv.catalog import parse_ref

from .main import Context, main, pass_ctx
from .render import data_options, human_size, out, print_data, print_table


def rerun_viewer() -> str | None:
    """The Rerun viewer (rerun-sdk's ``rerun`` command) where there is a display to open a
    window on: beside this Python (a virtual environment not activated) or on the PATH."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return None
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else shutil.which("rerun")


@main.command("view")
@click.argument("refs", nargs=-1, required=True, metavar="REF...")
@click.option("-o", "--output", type=click.Path(dir_okay=False), metavar="FILE.rrd",
              help="Write the recording here instead of opening a viewer.")
@click.option("--force", is_flag=True, help="Replace an existing FILE.rrd.")
@data_options(json_help="Print what was logged as JSON.")
@pass_ctx
def view(ctx: Context, refs, output, force, fmt):
    """Show artifacts on one timeline in Rerun (https://rerun.io): motions and syntheses
    (joints and bones), capture sessions (each camera's pose, intrinsics and images),
    silhouettes (over their cameras' images), volume sequences (voxel centres), skeleton
    curves (nodes by kind, edges) and humanoid rollouts (links). Each goes under
    world/DATASET/NAME; the timeline is `time`, in seconds.

    With a display and the `rerun` viewer, a viewer opens; otherwise (or with -o) the
    recording is written as FILE.rrd (default: ./DATASET-NAME.rrd of the first REF),
    to open with `rerun FILE.rrd` on any machine.

    \b
    Examples:
      pdbv view cmu-sample/131_01.motion
      pdbv view capture-sample/session capture-sample/silhouettes capture-sample/volumes \\
                capture-sample/curves capture-sample/tracked -o capture.rrd
    """
    from ..viewer import record_artifacts

    cat = ctx.open()
    viewer = rerun_viewer() if output is None else None
    if viewer is None:
        if output is None:
            dataset, name, _ = parse_ref(refs[0])
            output = f"{dataset}-{name}.rrd"
        if Path(output).exists() and not force:
            raise click.UsageError(f"{output} exists (--force replaces it)")
    logged = record_artifacts(cat, refs, output=output, viewer=viewer)
    if fmt:
        return print_data(fmt, [{"ref": ref, **item} for ref, item in logged.items()])
    print_table(None, ["artifact", "kind", "entity path", "frames"],
                [[ref, item["kind"], item["path"], item["frames"]] for ref, item in logged.items()])
    if viewer is not None:
        out.print("sent to the Rerun viewer")
    else:
        out.print(f"wrote {output} ({human_size(Path(output).stat().st_size)}); open it with: rerun {output}",
                  highlight=False)
