"""`pdbv ingest` and `pdbv export`: files into the catalog and artifacts out as files."""

from __future__ import annotations

import json
import sys

import click

from pdbv.catalog import CatalogError, StorageError

from .main import EXIT_FAILED, Context, main, pass_ctx
from .render import (
    data_options,
    err,
    out,
    print_data,
    print_result,
    print_tracebacks,
)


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
@data_options(json_help="Print the report as JSON.")
@pass_ctx
def ingest_cmd(ctx: Context, paths, dataset, units, frame_rate, dofs, joints, no_global_motion, canonical,
               manifest, no_manifest, follow_links, scheduler, workers, dry_run, fmt):
    """Ingest BVH files, DeepMimic clips and capture and sensor sessions (files or folders).

    Each file becomes a source artifact (its bytes as given) and a normalized `motion`
    (Parquet: metres, unit quaternions) with lineage to it, one dask task per file; a
    capture session (.mcap) its calibration instead, a sensor session (.sensors.parquet)
    its validated readings (the table `sensor_session`). A file
    that fails (does not parse, cannot be read or stored) is reported with file, line and
    reason, and leaves nothing in the catalog; the others are still ingested. Re-ingesting
    unchanged files does nothing. Symbolic links in a folder that lead out of it are
    reported and not followed unless --follow-links.

    \b
    Examples:
      pdbv ingest ~/mocap/cmu --dataset cmu
      pdbv ingest take1.bvh take2.bvh -d session7 --units cm --frame-rate 30 --dofs body --canonical
    """
    from ..ingest import ingest_paths
    from ..progress import RunProgress

    overrides = [f"motion.units={units}", f"motion.dofs={dofs}"]
    if frame_rate:
        overrides.append(f"motion.frame_rate={frame_rate}")
    if joints:
        overrides.append("motion.joints=" + json.dumps([j.strip() for j in joints.split(",") if j.strip()]))
    if no_global_motion:
        overrides.append("motion.global_motion=false")
    if canonical:
        overrides.append("motion.canonical=true")
    from ..ingest import IngestReport, collect_sources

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
        print_tracebacks(report.result.failed)
    if fmt:
        print_data(fmt, dict(run_id=report.result.run_id if report.result and not report.result.dry_run else None,
                   ingested=[dict(path=p, motion=r, cached=c) for p, r, c in report.ingested],
                   failed=[dict(path=p, error=e) for p, e in report.failed]))
    elif dry_run and report.result is not None:
        print_result(report.result, "ingest")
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

    from ..codecs import codec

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
