"""`pdbv capture`: building capture sessions, or filming synthetic ones with ground truth."""

from __future__ import annotations

from pathlib import Path

import click

from pdbv.catalog import CatalogError, parse_ref

from .main import Context, main, pass_ctx
from .render import (
    err,
    human_size,
    out,
)
from .run import run_one_stage, stage_default

_RENDER = "render_capture_session"


_WORKERS_HELP = "Worker processes of the local dask cluster (default: one per core)."
_SCHEDULER_HELP = "Run on an existing dask cluster (tcp://host:8786)."


def _output_and_run_options(output_help: str):
    """``-o/--output``, ``--scheduler`` and ``--workers``, then the context: what every
    command that films or simulates a session takes."""

    def decorate(fn):
        for option in (pass_ctx, click.option("--workers", type=click.IntRange(1), help=_WORKERS_HELP),
                       click.option("--scheduler", metavar="ADDRESS", help=_SCHEDULER_HELP),
                       click.option("-o", "--output", type=click.Path(dir_okay=False), help=output_help)):
            fn = option(fn)
        return fn

    return decorate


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
    out.print(f"wrote {output}: {len(cams)} cameras, {n_frames} frames, {human_size(len(data))}")


@capture_group.command("synth")
@click.argument("ref")
@click.option("--cameras", "n_cameras", type=click.IntRange(2, 64), default=stage_default(_RENDER, "n_cameras"),
              show_default=True)
@click.option("--size", default=stage_default(_RENDER, "width", "height", fmt="{}x{}"),
              show_default=True, help="Image size WIDTHxHEIGHT.")
@click.option("--start", type=click.IntRange(0), default=stage_default(_RENDER, "start"), show_default=True,
              help="First frame of the motion.")
# The stage's default is every frame (a workflow films whole takes); a command line is for a look.
@click.option("--frames", type=click.IntRange(0), default=30, show_default=True,
              help="Frames to film (0: all, the workflow stage's default).")
@click.option("--step", type=click.IntRange(1), default=stage_default(_RENDER, "step"), show_default=True,
              help="Take every STEP-th frame.")
@click.option("--format", "image_format", type=click.Choice(["jpeg", "png", "raw"]),
              default=stage_default(_RENDER, "image_format"), show_default=True)
@click.option("--no-distortion", is_flag=True, help="Ideal pinhole lenses (default: mild barrel distortion).")
@click.option("--distance", type=click.FloatRange(0.5, 20.0), default=stage_default(_RENDER, "distance"),
              show_default=True, help="Metres from the subject's centre to every camera (the nearest; see --fixed-distance).")
@click.option("--fixed-distance", is_flag=True,
              help="Keep --distance even where the subject's path leaves a camera's view (warned); by default "
                   "the rig stands back until every frame is in every view.")
@click.option("--height", "camera_height", type=click.FloatRange(0.0, 20.0),
              default=stage_default(_RENDER, "camera_height"), show_default=True,
              help="Metres above the floor of every camera.")
@click.option("--even-spacing", is_flag=True,
              help="Cameras every 360/N degrees (facing each other in pairs) instead of on N distinct lines of sight.")
@click.option("--seed", type=int, default=stage_default(_RENDER, "seed"), show_default=True)
@_output_and_run_options("Also write the session MCAP here.")
def capture_synth(ctx: Context, ref, n_cameras, size, start, frames, step, image_format, no_distortion, distance,
                  fixed_distance, camera_height, even_spacing, seed, output, scheduler, workers):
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
              "image_format": image_format, "seed": seed, "distinct_lines": not even_spacing, "distance": distance,
              "cover_path": not fixed_distance, "camera_height": camera_height, "high_camera_height": camera_height}
    if no_distortion:
        params["distortion"] = [0.0] * 5
    produced = run_one_stage(ctx, "capture-synth", dataset, "synth", inputs={"motion": f"dataset:motion?name={art.name}"},
                             params=params, title="capture synth", scheduler=scheduler, workers=workers)
    cat = ctx.open()
    session = produced["session"]
    m = session.metadata
    back = f", the rig stood back to {m['rig_distance_m']:g} m to keep the path in view" \
        if m.get("rig_distance_m") and m["rig_distance_m"] > distance else ""
    out.print(f"session {session.ref}: {len(m['cameras'])} cameras, {m['frames']} frames at {m['frame_rate']:g} fps, "
              f"{human_size(session.size)}{back}", highlight=False)
    for name in ("calibration", "truth_joints", "truth_volumes"):
        out.print(f"  {name}: {produced[name].ref}", highlight=False)
    if output:
        with open(output, "wb") as f:
            f.write(cat.get_bytes(session))
        out.print(f"wrote {output}")


_SENSORS = "simulate_sensor_session"


@capture_group.group("sensors")
def sensors_group():
    """Body-worn sensors (seed appendix A.2): motes that read each other's distance.

    \b
    A session is one Parquet file of pairwise readings (format in the README), ingested
    with `pdbv ingest NAME.sensors.parquet -d DATASET` or simulated from a motion with
    `pdbv capture sensors synth`; `pdbv capture sensors localize` turns one into a track
    per mote and, where motes sit on joints, a motion (`pdbv run capture-sensors -d
    DATASET` does every session of a dataset).
    """


@sensors_group.command("synth")
@click.argument("ref")
@click.option("--sensors", "n_sensors", type=click.IntRange(3, 1024), default=stage_default(_SENSORS, "n_sensors"),
              show_default=True, help="Motes: on the joints first, then on the limbs' surface.")
@click.option("--noise", "noise_m", type=click.FloatRange(0.0), default=stage_default(_SENSORS, "noise_m"),
              show_default=True, help="Standard deviation of a reading's error, metres.")
@click.option("--asymmetry", type=click.FloatRange(0.0), default=stage_default(_SENSORS, "asymmetry"),
              show_default=True, help="Typical relative difference of a pair's two readings (the motes' gains).")
@click.option("--dropout", type=click.FloatRange(0.0, 1.0, max_open=True), default=stage_default(_SENSORS, "dropout"),
              show_default=True, help="Share of readings lost.")
@click.option("--range", "max_range", type=click.FloatRange(0.0, min_open=True), default=None,
              help="Metres beyond which nothing is heard (default: no limit).")
@click.option("--frames", type=click.IntRange(0), default=stage_default(_SENSORS, "frames"), show_default=True,
              help="Frames to simulate (0: all).")
@click.option("--seed", type=int, default=stage_default(_SENSORS, "seed"), show_default=True,
              help="Draws the motes' places on the limbs, their gains, the noise and the dropout.")
@_output_and_run_options("Also write the session Parquet here.")
def sensors_synth(ctx: Context, ref, n_sensors, noise_m, asymmetry, dropout, max_range, frames, seed, output,
                  scheduler, workers):
    """Put simulated motes on motion REF (dataset/name) and record their readings.

    Each mote transmits and receives with its own gain, so a pair's two readings differ;
    readings are noisy and some are lost. Stored in REF's dataset with lineage, as a sensor
    session whose metadata also holds the motes' true positions.

    \b
    Examples:
      pdbv capture sensors synth cmu-sample/131_01.motion --sensors 20 -o walk.sensors.parquet
      pdbv catalog query "SELECT count(*) FROM sensor_session WHERE distance IS NULL"
    """
    dataset, _, _ = parse_ref(ref)
    art = ctx.open().get(ref)
    if art.kind != "motion":
        raise CatalogError(f"{art.ref} is a {art.kind}, not a motion")
    params = {"n_sensors": n_sensors, "noise_m": noise_m, "asymmetry": asymmetry, "dropout": dropout,
              "max_range": max_range, "frames": frames, "seed": seed}
    produced = run_one_stage(ctx, "sensors-synth", dataset, "sensors",
                             inputs={"motion": f"dataset:motion?name={art.name}"}, params=params,
                             title="capture sensors synth", scheduler=scheduler, workers=workers)
    session = produced["session"]
    m = session.metadata
    out.print(f"session {session.ref}: {m['sensors']} motes, {m['frames']} frames at {m['frame_rate']:g} fps, "
              f"{100 * m['lost_share']:.0f}% of readings lost, {human_size(session.size)}", highlight=False)
    if output:
        Path(output).write_bytes(ctx.open().get_bytes(session))
        out.print(f"wrote {output}")


@sensors_group.command("localize")
@click.argument("ref")
@click.option("--frames-per-task", type=click.IntRange(1), default=None,
              help="Frames localized per dask task (default: the workflow's, 2500).")
@click.option("--seed-method", is_flag=True,
              help="The dissertation's method as it is: each frame alone, no gain calibration, no least-squares "
                   "fit (to compare).")
@click.option("--workers", type=click.IntRange(1), help=_WORKERS_HELP)
@click.option("--scheduler", metavar="ADDRESS", help=_SCHEDULER_HELP)
@pass_ctx
def sensors_localize(ctx: Context, ref, frames_per_task, seed_method, workers, scheduler):
    """Localize the motes of sensor session REF (dataset/name) from their readings alone.

    The workflow `capture-sensors` on this one session: each mote's gains calibrated over
    the take, the frames localized in dask tasks (the seed's symmetrization and landmarks,
    Isomap through Landmark MDS, then a least-squares fit to the readings), the pieces
    joined, the body stood upright (Y up, facing +Z; a mirror image undone by the way its
    limbs bend). Stored beside REF: the tracks (SQL table `sensor_tracks`), a picture and,
    where motes sit on joints, the motion NAME.sensed, which `pdbv imitate` and `pdbv
    export bvh` take. Body-worn motes see only each other, so the motion stays in place.

    \b
    Examples:
      pdbv capture sensors localize s/walk.sensors
      pdbv catalog query "SELECT frame, avg(residual_m) FROM sensor_tracks GROUP BY frame"
      pdbv imitate s/walk.sensed --mode pinned
    """
    from .render import print_result
    from .run import run_named, stage_outputs

    dataset, _, _ = parse_ref(ref)
    art = ctx.open().get(ref)
    if art.kind != "sensor-readings":
        raise CatalogError(f"{art.ref} is a {art.kind}, not a sensor session's readings (ingest a *.sensors.parquet "
                           f"or run `pdbv capture sensors synth`)")
    source = f"dataset:sensor-readings?name={art.name}"
    inputs = {stage: {"session": source} for stage in ("calibration", "localized", "tracks")}
    overrides = [f"localized.frames_per_task={frames_per_task}"] if frames_per_task else []
    from ..runner import RunFailed

    # The tracks stand without a motion (motes not on joints): its failure alone is a note.
    result = run_named(ctx, "capture-sensors", dataset, overrides=overrides, inputs=inputs,
                       preset="seed" if seed_method else None, scheduler=scheduler, workers=workers, keep_going=True)
    print_result(result, "capture sensors localize")
    failed = [s for s in result.failed if s.stage != "sensed"] or [s for s in result.slots if s.status == "skipped"]
    if failed:
        first = failed[0]
        raise RunFailed(f"stage {first.stage!r} (member {first.member}) failed: {first.error}",
                        run_id=result.run_id, failures=failed)
    tracks = stage_outputs(result, "tracks")
    motion = stage_outputs(result, "sensed").get("motion")
    no_motion = next((s.error for s in result.failed if s.stage == "sensed"), None)
    m = tracks["table"].metadata
    error = f", error to the truth {100 * m['error_m']:.2f} cm (similarity-aligned)" if "error_m" in m else ""
    out.print(f"tracks {tracks['table'].ref}: {m['sensors']} motes, {m['frames']} frames, fit residual "
              f"{100 * m['mean_residual_m']:.2f} cm{error}" + ("; mirror image undone" if m["mirrored"] else ""),
              highlight=False)
    if motion is not None:
        out.print(f"motion {motion.ref}: {len(motion.metadata['joints'])} joints at {motion.metadata['frame_rate']:g} "
                  f"fps", highlight=False)
    elif no_motion:
        err.print(f"no motion: {no_motion} (the motes' names say which joints they sit on)", highlight=False)
    out.print(f"picture: {ctx.get_command(tracks['report'].ref)}", soft_wrap=True, highlight=False)
