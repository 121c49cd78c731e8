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
@click.option("--connect", "url", metavar="URL",
              help="Send the recording to the Rerun viewer already running at URL, on this machine or "
                   "another (rerun+http://HOST:PORT/relay), instead of opening one.")
@click.option("--port", type=click.IntRange(1, 65535), default=None, metavar="PORT",
              help="The port of the viewer opened on this machine, or of the one already open there "
                   "(default: rerun's own, 9876).")
@data_options(json_help="Print what was logged as JSON.")
@pass_ctx
def view(ctx: Context, refs, output, force, url, port, fmt):
    """Show artifacts on one timeline in Rerun (https://rerun.io): motions and syntheses
    (joints and bones), capture sessions (each camera's pose, intrinsics and images),
    silhouettes (over their cameras' images), volume sequences (voxel centres), skeleton
    curves (nodes by kind, edges) and humanoid rollouts (links). Each goes under
    world/DATASET/NAME; the timeline is `time`, in seconds.

    With a display and the `rerun` viewer (rerun-sdk installs it), the recording goes to the
    viewer open on this machine, or to one started for it, which stays open after pdbv
    exits. With --connect it goes to a viewer already running anywhere. Otherwise (or with
    -o) it is written as FILE.rrd (default: ./DATASET-NAME.rrd of the first REF), to open
    with `rerun FILE.rrd` on any machine.

    \b
    Examples:
      pdbv view cmu-sample/131_01.motion
      pdbv view capture-sample/session capture-sample/silhouettes capture-sample/volumes \\
                capture-sample/curves capture-sample/tracked -o capture.rrd
      pdbv view cmu-sample/131_01.motion --connect rerun+http://workstation:9876/relay
    """
    from .. import viewer as rerun_io

    if output is not None and (url or port):
        raise click.UsageError("-o writes a file; --connect and --port send to a viewer: give one or the other")
    if url is not None:
        if port is not None:
            raise click.UsageError("--connect names the viewer's port in its URL; --port is for a viewer on this machine")
        rerun_io.viewer_address(url)  # a malformed URL fails before the catalog is read
    cat = ctx.open()
    rerun_io.viewable_artifacts(cat, refs)  # before a viewer opens for them
    viewer = rerun_viewer() if output is None and url is None else None
    if url is None and viewer is not None:
        url = rerun_io.open_viewer(viewer, port or rerun_io.VIEWER_PORT)
    elif url is None and port is not None:
        raise click.UsageError("--port needs a display to open the viewer on (DISPLAY or WAYLAND_DISPLAY)")
    if url is None:
        if output is None:
            dataset, name, _ = parse_ref(refs[0])
            output = f"{dataset}-{name}.rrd"
        if Path(output).exists() and not force:
            raise click.UsageError(f"{output} exists (--force replaces it)")
    logged = rerun_io.record_artifacts(cat, refs, output=output, url=url)
    if fmt:
        return print_data(fmt, [{"ref": ref, **item} for ref, item in logged.items()])
    print_table(None, ["artifact", "kind", "entity path", "frames"],
                [[ref, item["kind"], item["path"], item["frames"]] for ref, item in logged.items()])
    if url is not None:
        out.print(f"sent to the Rerun viewer at {url}", highlight=False)
    else:
        out.print(f"wrote {output} ({human_size(Path(output).stat().st_size)}); open it with: rerun {output}",
                  highlight=False)
