"""Markerless capture (seed App. A.1): sessions, carving, skeleton curves, model and motion.

Each stage: decode inputs -> one library call -> encode outputs (see :mod:`pdbv.workflows.registry`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from pdbv.capture.model import capture_motion
from pdbv.capture.nss import NonlinearSphericalShells
from pdbv.capture.sensors import (
    SensorLocalizationParams,
    SensorReadingParams,
    body_sensor_positions,
)
from pdbv.capture.silhouettes import SilhouetteParams
from pdbv.capture.synthetic import SyntheticRig
from pdbv.capture.tracking import VolumeTrackingParams

from ..registry import Output, StageContext, library_default, library_kwargs, stage


@stage("validate_capture_session", inputs={"session": "capture-session"}, outputs={"calibration": "json"},
       version="2")
def validate_capture_session(*, session: bytes, params: None, ctx: StageContext) -> dict:
    """Validate a capture-session MCAP (CRCs, calibrations, image sizes, time stamps, frame
    sets) and extract its calibration: cameras, capture volume, frame times."""
    from pdbv.ingest import read_session

    meta = ctx.input_metadata["session"]
    parsed = read_session(session, source=meta.get("source_path", ctx.input_names["session"]))
    decoded = parsed.check_images()  # broken pixels are refused here, not mid-capture
    volume = parsed.capture_volume
    calibration = {"cameras": [c.to_dict() for c in parsed.cameras.values()],
                   "capture_volume": None if volume is None else volume.tolist(),
                   "frame_times": parsed.frame_times.round(9).tolist(), "gaps": parsed.gaps,
                   "metadata": parsed.metadata}
    return {"calibration": Output(calibration, {**parsed.summary(), "images_decoded": decoded})}


@stage("validate_sensor_session", inputs={"session": "sensor-session"}, outputs={"readings": "sensor-readings"},
       version="2")
def validate_sensor_session(*, session: bytes, params: None, ctx: StageContext) -> dict:
    """Validate a body-worn sensor session (``ingest.sensor_session``: column types, motes in
    range, no self-readings or pairs read twice, distances at least 0, every frame read) and
    store its readings as the table ``sensor_session``."""
    import pyarrow.parquet as pq

    from pdbv.ingest.sensor_session import (
        SensorSessionError,
        sensor_session_from_table,
        sensor_session_table,
    )

    source = ctx.input_metadata["session"].get("source_path", ctx.input_names["session"])
    try:
        table = pq.read_table(pa.BufferReader(session))
    except (OSError, pa.ArrowException) as exc:
        raise SensorSessionError(f"not a readable Parquet file ({exc})", source=source) from None
    parsed = sensor_session_from_table(table, source)
    n_frames, n = parsed.readings.shape[:2]
    return {"readings": Output(sensor_session_table(parsed),
                               {"table": "sensor_session", "sensors": n, "frames": n_frames,
                                "frame_rate": parsed.frame_rate, "lost_share": parsed.lost_share,
                                "truth": parsed.truth is not None})}


@dataclass
class GridParams:
    """Options of ``carving_lookup_table``.

    Attributes
    ----------
    resolution : int
        Voxels along the longest side of the bounds.
    voxel_size : float
        Metres; when set (> 0) it wins over ``resolution``.
    extent : float
        Without a ``capture_volume`` in the session: a cube of this edge (m) about the
        point nearest every camera's optical axis.
    """

    resolution: int = 128
    voxel_size: float = 0.0
    extent: float = 2.0


@stage("carving_lookup_table", inputs={"calibration": "json"}, outputs={"table": "array"}, params=GridParams,
       version="1")
def carving_lookup_table(*, calibration: dict, params: GridParams, ctx: StageContext) -> dict:
    """The voxel grid of the capture volume and every voxel centre's pixel in every camera.

    It depends only on (grid, calibration): the workflow's memo reuses it for every run."""
    from pdbv.capture.carving import VoxelGrid, build_lookup_table, capture_bounds
    from pdbv.ingest import Camera

    cameras = [Camera.from_dict(c) for c in calibration["cameras"]]
    bounds = capture_bounds(cameras, calibration.get("capture_volume"), params.extent)
    grid = VoxelGrid.from_bounds(bounds, params.resolution, params.voxel_size or None)
    table = build_lookup_table(grid, cameras)
    return {"table": Output(table.to_arrays(), {"digest": table.digest, "voxels": grid.n_voxels,
                                                "shape": list(grid.shape), "voxel_size": grid.voxel_size,
                                                "cameras": len(table.cameras)})}


def _frames_of(ctx: StageContext, n: int) -> tuple[int, int]:
    start, stop = ctx.frames or (0, n)
    return start, min(stop, n)


@stage("extract_silhouettes", inputs={"calibration": "json", "session": "capture-session"},
       outputs={"silhouettes": "array"}, params=SilhouetteParams, version="1")
def extract_silhouettes(*, calibration: dict, session: bytes, params: SilhouetteParams, ctx: StageContext) -> dict:
    """Silhouettes by background subtraction for the task's frames, every camera (bit-packed).

    ``calibration`` (from ingest) carries the session's frame count, by which the workflow
    splits the session into tasks."""
    from pdbv.capture.silhouettes import pack_masks, session_silhouettes
    from pdbv.ingest import read_session

    parsed = read_session(session, source=ctx.input_names["session"])
    start, stop = _frames_of(ctx, parsed.n_frames)
    masks = session_silhouettes(parsed, params, start, stop)
    names = list(parsed.cameras)
    stacked = np.stack([masks[n] for n in names], axis=1)  # (F, C, H, W)
    arrays = {"masks": pack_masks(stacked), "width": np.array(stacked.shape[-1]), "cameras": np.array(names),
              "frames": np.arange(start, stop), "times": parsed.frame_times[start:stop]}
    return {"silhouettes": Output(arrays, {"frames": [start, stop], "cameras": len(names),
                                           "foreground_fraction": round(float(stacked.mean()), 5)})}


@dataclass
class CarveParams:
    """Options of ``carve_volumes``.

    Attributes
    ----------
    min_cameras : int
        T: cameras that must see a voxel inside their silhouette; 0 means every camera
        (T = N, the visual hull), which measured best on the default rig.
    """

    min_cameras: int = 0


@stage("carve_volumes", inputs={"silhouettes": "array", "table": "array"}, outputs={"volumes": "volume-sequence"},
       params=CarveParams, version="2")
def carve_volumes(*, silhouettes: dict, table: dict, params: CarveParams, ctx: StageContext) -> dict:
    """Voxel carving of the task's frames through the lookup table."""
    from pdbv.capture.carving import LookupTable, VolumeSequence, carve
    from pdbv.capture.silhouettes import unpack_masks

    lut = LookupTable.from_arrays(table)
    cams = [str(c) for c in silhouettes["cameras"]]
    if cams != lut.cameras:
        raise ValueError(f"the silhouettes' cameras {cams} are not the lookup table's {lut.cameras}")
    masks = unpack_masks(silhouettes["masks"], int(silhouettes["width"]))
    t = params.min_cameras or len(cams)
    occ = np.stack([carve(list(frame), lut, t) for frame in masks])
    seq = VolumeSequence(lut.grid, occ, silhouettes["frames"], silhouettes["times"], t)
    return {"volumes": Output(seq.to_arrays(), {"frames": [int(seq.frames[0]), int(seq.frames[-1]) + 1],
                                                "min_cameras": t, "mean_voxels": float(occ.sum(axis=(1, 2, 3)).mean())})}


@dataclass
class VolumeReportParams:
    """Options of ``assemble_volumes``.

    Attributes
    ----------
    picture_frame : int
        The frame the pictures show; -1: the middle one.
    """

    picture_frame: int = -1


@stage("assemble_volumes", inputs={"session": "capture-session", "silhouettes": "list[array]",
                                   "volumes": "list[volume-sequence]"},
       outputs={"volumes": "volume-sequence", "silhouettes_report": "report", "volume_report": "report"},
       params=VolumeReportParams, version="1")
def assemble_volumes(*, session: bytes, silhouettes: list, volumes: list, params: VolumeReportParams,
                     ctx: StageContext) -> dict:
    """One session's volume batches as one ``volume-sequence``, with its pictures: one frame's
    silhouettes in every camera and the carved volume from two viewpoints."""
    from pdbv.capture.carving import VolumeSequence, occupied_points
    from pdbv.capture.report import silhouettes_png, volume_png
    from pdbv.capture.silhouettes import unpack_masks
    from pdbv.ingest import read_session

    seq = VolumeSequence.concatenate([VolumeSequence.from_arrays(v) for v in volumes])
    parsed = read_session(session, source=ctx.input_names["session"])
    k = len(seq.frames) // 2 if params.picture_frame < 0 else min(params.picture_frame, len(seq.frames) - 1)
    frame = int(seq.frames[k])
    part = next(s for s in silhouettes if frame in set(s["frames"].tolist()))
    masks = unpack_masks(part["masks"][list(part["frames"]).index(frame)], int(part["width"]))
    names = [str(c) for c in part["cameras"]]
    sil_png = silhouettes_png({n: parsed.image(frame, n) for n in names}, dict(zip(names, masks, strict=True)),
                              f"{ctx.member}: silhouettes of frame {frame}")
    up = {"x": 0, "y": 1, "z": 2}.get(parsed.metadata.get("up_axis", "y"), 1)
    vol_png = volume_png(occupied_points(seq.occupancy[k], seq.grid), f"{ctx.member}: frame {frame}", up_axis=up)
    counts = seq.occupancy.reshape(len(seq.frames), -1).sum(axis=1)
    empty = int((counts == 0).sum())
    meta = {"frames": len(seq.frames), "shape": list(seq.grid.shape), "voxel_size": seq.grid.voxel_size,
            "min_cameras": seq.min_cameras, "mean_voxels": float(counts.mean()), "empty_frames": empty,
            "warnings": [f"{empty} of {len(seq.frames)} frames carve to no voxels (the subject outside some "
                         f"camera's view, or empty silhouettes); later stages skip them"] if empty else []}
    return {"volumes": Output(seq.to_arrays(), meta),
            "silhouettes_report": Output(sil_png, {"frame": frame}, media_type="image/png"),
            "volume_report": Output(vol_png, {"frame": frame}, media_type="image/png")}


@dataclass
class SyntheticSessionParams(SyntheticRig):
    """Options of ``render_capture_session``: the rig (``capture.synthetic.SyntheticRig``)
    and which frames to film.

    Attributes
    ----------
    start, frames, step : int
        The motion's frames ``start``, ``start + step``, ... (``frames`` of them; 0: to the end).
    truth_resolution : int
        Voxels along the longest side of the capture volume for the ground-truth occupancy
        (the default grid of ``carving_lookup_table``).
    """

    start: int = 0
    frames: int = 0
    step: int = 1
    truth_resolution: int = 128


@stage("render_capture_session", inputs={"motion": "motion"},
       outputs={"session": "capture-session", "calibration": "json", "truth_joints": "table",
                "truth_volumes": "volume-sequence"}, params=SyntheticSessionParams, version="1")
def render_capture_session(*, motion, params: SyntheticSessionParams, ctx: StageContext) -> dict:
    """Film a motion with a synthetic multi-camera rig: the capture-session MCAP, its
    calibration (read back from the MCAP, so it is validated), and the ground truth: joint
    positions per frame and occupancy on the default carving grid."""
    from pdbv.capture import VolumeSequence, VoxelGrid, render_session
    from pdbv.capture.body import occupancy
    from pdbv.ingest import read_session, resample

    if params.step < 1 or params.start < 0 or params.start >= motion.n_frames:
        raise ValueError(f"start={params.start}, step={params.step} do not fit a motion of {motion.n_frames} frames")
    stop = motion.n_frames if params.frames <= 0 else min(motion.n_frames, params.start + params.frames * params.step)
    # Decimation by an integer step keeps the source frames themselves.
    clip = resample(motion.with_frames(slice(params.start, stop)), motion.frame_rate / params.step)
    synthetic = render_session(clip, params, subject=ctx.member or "synthetic",
                               progress=lambda done, total: ctx.progress(done, total, "frames filmed"))
    parsed = read_session(synthetic.mcap, source=f"{ctx.member}.mcap")
    calibration = {"cameras": [c.to_dict() for c in parsed.cameras.values()],
                   "capture_volume": synthetic.capture_volume.tolist(), "frame_times": parsed.frame_times.tolist(),
                   "gaps": parsed.gaps, "metadata": parsed.metadata}
    rows = [{"frame": k, "time": k / clip.frame_rate, "joint": name, "x": float(p[k, 0]), "y": float(p[k, 1]),
             "z": float(p[k, 2])} for name, p in synthetic.joint_positions.items() for k in range(clip.n_frames)]
    grid = VoxelGrid.from_bounds(synthetic.capture_volume, params.truth_resolution)
    occ = np.empty((clip.n_frames, *grid.shape), dtype=bool)
    for k in range(clip.n_frames):
        occ[k] = occupancy(synthetic.body, grid, k)
        ctx.progress(k + 1, clip.n_frames, "truth volumes")
    truth = VolumeSequence(grid, occ, np.arange(clip.n_frames), parsed.frame_times, 0)
    summary = parsed.summary()
    coverage = {"frames_outside_view": len(synthetic.frames_outside), "covering_distance_m": synthetic.covering_distance,
                "rig_distance_m": synthetic.distance, "warnings": synthetic.warnings}
    return {"session": Output(synthetic.mcap, {**summary, **coverage, "synthetic": True,
                                               "source_motion": ctx.input_names["motion"]}),
            "calibration": Output(calibration, summary),
            "truth_joints": Output(pa.Table.from_pylist(rows), {"table": "truth_joints", "frames": clip.n_frames}),
            "truth_volumes": Output(truth.to_arrays(), {"frames": clip.n_frames, "shape": list(grid.shape),
                                                        "voxel_size": grid.voxel_size, "ground_truth": True})}


@dataclass
class SkeletonCurveParams:
    """Options of ``skeleton_curves``; see ``capture.nss.NonlinearSphericalShells``.

    Attributes
    ----------
    picture_frame : int
        The frame the picture shows; -1: the middle one.
    """

    neighborhood: str = library_default(NonlinearSphericalShells, "neighborhood")
    n_neighbors: int = library_default(NonlinearSphericalShells, "n_neighbors")
    n_shells: int = library_default(NonlinearSphericalShells, "n_shells")
    landmarks: int = library_default(NonlinearSphericalShells, "landmarks")
    separation: float = library_default(NonlinearSphericalShells, "separation")
    min_branch_shells: int = library_default(NonlinearSphericalShells, "min_branch_shells")
    max_points: int = library_default(NonlinearSphericalShells, "max_points")
    split_disconnected: bool = library_default(NonlinearSphericalShells, "split_disconnected")
    picture_frame: int = -1


@stage("skeleton_curves", inputs={"volumes": "volume-sequence"},
       outputs={"curves": "skeleton-curves", "report": "report"}, params=SkeletonCurveParams, version="2")
def skeleton_curves(*, volumes: dict, params: SkeletonCurveParams, ctx: StageContext) -> dict:
    """Nonlinear spherical shells on every frame of a volume sequence: the skeleton curve per
    frame (one row per node), and a picture of one frame's volume, its intrinsic "Da Vinci"
    volume and its skeleton curve."""
    from pdbv.capture import VolumeSequence, occupied_points
    from pdbv.capture.report import skeleton_curve_png

    seq = VolumeSequence.from_arrays(volumes)
    options = library_kwargs(params, NonlinearSphericalShells)
    k_pic = len(seq.frames) // 2 if params.picture_frame < 0 else min(params.picture_frame, len(seq.frames) - 1)
    tables, leaves, png = [], [], b""
    for k, frame in enumerate(seq.frames):
        points = occupied_points(seq.occupancy[k], seq.grid)
        if len(points) < 50:
            leaves.append(0)
            continue
        nss = NonlinearSphericalShells(**options).fit(points)
        curve = nss.curve_
        tables.append(curve.to_table(int(frame), float(seq.times[k])))
        leaves.append(len(curve.leaves))
        if k == k_pic:
            png = skeleton_curve_png(nss.points_, nss.embedding_, curve, f"{ctx.member}: frame {int(frame)}")
    if not tables:
        raise ValueError("no frame of the volume sequence has enough occupied voxels for a skeleton curve")
    table = pa.concat_tables(tables)
    counts = np.bincount(leaves, minlength=6).tolist()
    meta = {"table": "skeleton_curves", "frames": len(seq.frames), "leaves_histogram": counts,
            "median_leaves": float(np.median(leaves))}
    return {"curves": Output(table, meta), "report": Output(png, {"frame": int(seq.frames[k_pic])}, media_type="image/png")}


@dataclass
class ModelMotionParams:
    """Options of ``capture_model_motion``; see ``capture.model``.

    Attributes
    ----------
    bend : float
        Pass 1: a link ends where the skeleton points leave its chord by this fraction of
        the chord's length.
    cutoff : float
        Pass 3: low-pass cut-off of the joint positions, Hz (0: none).
    """

    bend: float = library_default(capture_motion, "bend")
    cutoff: float = library_default(capture_motion, "cutoff")


@stage("capture_model_motion", inputs={"volumes": "volume-sequence", "curves": "list[skeleton-curves]"},
       outputs={"motion": "motion"}, params=ModelMotionParams, version="2")
def capture_model_motion(*, volumes: dict, curves: list, params: ModelMotionParams, ctx: StageContext) -> dict:
    """Model and motion capture from the skeleton curves of a sequence (three passes; the
    curves may come in frame batches): a kinematic model derived from the volumes alone and
    its motion, BVH-exportable."""
    from pdbv.capture.nss import SkeletonCurve

    df = pa.concat_tables(curves).to_pandas()
    frames = sorted(df["frame"].unique())
    per_frame = [SkeletonCurve.from_table(df[df["frame"] == f].sort_values("node").to_dict("list")) for f in frames]
    times = np.array([df.loc[df["frame"] == f, "time"].iloc[0] for f in frames])
    rate = float(1.0 / np.median(np.diff(times))) if len(times) > 1 and np.all(np.diff(times) > 0) else 30.0
    motion, model, maps = capture_motion(per_frame, rate, **library_kwargs(params, capture_motion))
    motion.metadata.update({"source": "pdbv capture", "capture_frames": [int(f) for f in frames]})
    seen = [float(np.mean([mp[m] is not None for mp in maps])) for m in range(len(model.parents))]
    total = len(volumes["frames"])
    meta = {"frames": motion.n_frames, "frame_rate": rate, "joints": motion.skeleton.n_joints,
            "model_branches": len(model.parents), "branch_parents": model.parents,
            "links_per_branch": [len(f) + 1 for f in model.fractions], "branch_seen_fraction": seen,
            "session_frames": total,
            "warnings": [f"the captured motion keeps {motion.n_frames} of the session's {total} frames: the others "
                         "had no skeleton curve (empty volumes)"] if motion.n_frames < total else []}
    return {"motion": Output(motion, meta)}


@dataclass
class VolumeTrackingStageParams(VolumeTrackingParams):
    """Options of ``track_model_motion``: the fit (``capture.tracking.VolumeTrackingParams``) and its picture.

    Attributes
    ----------
    picture_frame : int
        The frame the picture shows; -1: the middle one.
    """

    picture_frame: int = -1


@stage("track_model_motion", inputs={"volumes": "volume-sequence", "curves": "list[skeleton-curves]"},
       outputs={"motion": "motion", "frames": "table", "report": "report"}, params=VolumeTrackingStageParams, version="3")
def track_model_motion(*, volumes: dict, curves: list, params: VolumeTrackingStageParams, ctx: StageContext) -> dict:
    """Model-based tracking: a capsule body model fitted to every frame's volume from its
    neighbour's pose, so that limbs are followed where they touch (``capture.tracking``).
    Outputs the tracked motion over canonical joints (BVH-exportable, imitable), a table of
    each frame's fit residual and whether it was tracked or initialised from NSS, and a
    picture. The motion's metadata has the model's height, arm length and shoulder width
    as the tracking chose them (``height_m``, ``arm_length_m``, ``shoulder_width_m``,
    ``trunk_length_m``)."""
    from pdbv.capture import VolumeSequence, occupied_points
    from pdbv.capture.nss import SkeletonCurve
    from pdbv.capture.report import tracking_png
    from pdbv.capture.tracking import motion_from_track, track_volumes

    seq = VolumeSequence.from_arrays(volumes)
    df = pa.concat_tables(curves).to_pandas()
    by_frame = {int(f): g for f, g in df.groupby("frame")}
    keep = [k for k, f in enumerate(seq.frames) if int(f) in by_frame]
    if not keep:
        raise ValueError("no frame of the volume sequence has a skeleton curve to start tracking from")
    points = [occupied_points(seq.occupancy[k], seq.grid) for k in keep]

    def curve_of(i: int) -> SkeletonCurve:
        rows = by_frame[int(seq.frames[keep[i]])].sort_values("node")
        return SkeletonCurve.from_table(rows.to_dict("list"))

    tracked = track_volumes(points, seq.grid.voxel_size, curve_of, params,
                            progress=lambda done, total: ctx.progress(done, total, "frames tracked"))
    times = np.asarray(seq.times)[keep]
    rate = float(1.0 / np.median(np.diff(times))) if len(times) > 1 and np.all(np.diff(times) > 0) else 30.0
    motion = motion_from_track(tracked, rate)
    frames = [int(seq.frames[k]) for k in keep]
    motion.metadata.update({"source": "pdbv capture (tracked)", "capture_frames": frames})
    table = pa.table({"frame": pa.array(frames, pa.int64()), "time": pa.array(times, pa.float64()),
                      "residual_m": pa.array(tracked.residual, pa.float64()),
                      "initialised": pa.array(tracked.initialised, pa.bool_())})
    k = len(keep) // 2 if params.picture_frame < 0 else min(params.picture_frame, len(keep) - 1)
    png = tracking_png(points[k], tracked.positions[k], tracked.model.parents, tracked.model.joints,
                       tracked.residual, tracked.initialised, seq.grid.voxel_size, frames[k], f"{ctx.member}: tracked")
    n_init = int(tracked.initialised.sum())
    total = len(seq.frames)
    poor = int((tracked.residual > params.reinit_residual * seq.grid.voxel_size).sum())
    warnings = []
    if len(keep) < total:
        warnings.append(f"the tracked motion keeps {len(keep)} of the session's {total} frames: the others had no "
                        "skeleton curve (empty volumes)")
    if poor:
        warnings.append(f"{poor} of {len(keep)} frames fit poorly (residual above {params.reinit_residual} voxels)")
    meta = {"frames": len(keep), "frame_rate": rate, "joints": motion.skeleton.n_joints, "tracked_frames": len(keep) - n_init,
            "initialised_frames": n_init, "poor_frames": poor,
            "residual_voxels_median": float(np.median(tracked.residual) / seq.grid.voxel_size),
            "height_m": tracked.model.height, "arm_length_m": tracked.model.arm_length,
            "shoulder_width_m": tracked.model.shoulder_width, "trunk_length_m": tracked.model.trunk_length,
            "session_frames": total, "warnings": warnings}
    return {"motion": Output(motion, meta), "frames": Output(table, {"table": "tracking_frames"}),
            "report": Output(png, {"frame": frames[k]}, media_type="image/png")}


@dataclass
class SensorSynthParams:
    """Options of ``simulate_sensor_session``: motes on a motion's body and their readings
    (``capture.sensors.body_sensor_positions``, ``SensorReadingParams``).

    Attributes
    ----------
    n_sensors : int
        Motes: the joints first, then limb surfaces.
    surface : float
        Metres a surface mote sits off its bone's axis.
    frames, step : int
        Frames to simulate (0: all) and every step-th frame of the motion.
    seed : int
        The motes' gains, the noise and the dropout.
    """

    n_sensors: int = 20
    surface: float = library_default(body_sensor_positions, "surface")
    noise_m: float = library_default(SensorReadingParams, "noise_m")
    asymmetry: float = library_default(SensorReadingParams, "asymmetry")
    dropout: float = library_default(SensorReadingParams, "dropout")
    max_range: float | None = library_default(SensorReadingParams, "max_range")
    frames: int = 0
    step: int = 1
    seed: int = 0


@stage("simulate_sensor_session", inputs={"motion": "motion"}, outputs={"session": "sensor-readings"},
       params=SensorSynthParams, version="2")
def simulate_sensor_session(*, motion, params: SensorSynthParams, ctx: StageContext) -> dict:
    """Motes on a motion's body and their pairwise readings over the take: a sensor session
    (the Parquet table of ``ingest.sensor_session``, the motes' true positions in it)."""
    from pdbv.capture.sensors import simulate_readings
    from pdbv.ingest import canonical_joint_positions, resample
    from pdbv.ingest.sensor_session import SensorSession, sensor_session_table

    if params.step < 1:
        raise ValueError(f"step={params.step}: at least 1")
    stop = motion.n_frames if params.frames <= 0 else min(motion.n_frames, params.frames * params.step)
    clip = resample(motion.with_frames(slice(0, stop)), motion.frame_rate / params.step)
    positions, names = body_sensor_positions(canonical_joint_positions(clip), params.n_sensors, params.surface,
                                             params.seed)
    reading = SensorReadingParams(**library_kwargs(params, SensorReadingParams))
    readings = simulate_readings(positions, reading, params.seed)
    simulated = SensorSession(readings, names, clip.frame_rate, positions)
    table = sensor_session_table(simulated)
    return {"session": Output(table, {"table": "sensor_session", "sensors": len(names), "frames": clip.n_frames,
                                      "frame_rate": clip.frame_rate, "lost_share": simulated.lost_share,
                                      "synthetic": True,
                                      "source_motion": ctx.input_names["motion"]})}


def _sensor_session(table: pa.Table, ctx: StageContext, frames: tuple[int, int] | None = None,
                    with_truth: bool = False):
    from pdbv.ingest.sensor_session import sensor_session_from_table

    return sensor_session_from_table(table, ctx.input_names["session"], frames, with_truth)


@stage("calibrate_sensor_session", inputs={"session": "sensor-readings"}, outputs={"calibration": "array"},
       params=SensorLocalizationParams, version="1")
def calibrate_sensor_session(*, session: pa.Table, params: SensorLocalizationParams, ctx: StageContext) -> dict:
    """Each mote's gains over a sensor session (``capture.sensors.calibrate_sensors``): the
    difference from the ratios of every frame's readings, the sum fitted with the geometry
    of frames spread over the take. One per session, shared by its localization tasks."""
    from pdbv.capture.sensors import SensorCalibration, calibrate_sensors

    parsed = _sensor_session(session, ctx)
    n = len(parsed.sensors)
    if params.calibrate_gains:
        calibration = calibrate_sensors(parsed.readings, params)
    else:
        calibration = SensorCalibration(np.zeros(n), np.zeros(n))
    a, b = calibration.gain_difference, calibration.gain_sum
    return {"calibration": Output(calibration.to_arrays(), {
        "sensors": n, "frames": len(parsed.readings), "calibrated": params.calibrate_gains,
        "gain_sums_fitted": bool(b.any()),
        # as the spread of what each mote does to a distance, per cent
        "gain_difference_spread_pct": round(float(100 * np.std(a / 2)), 3),
        "gain_sum_spread_pct": round(float(100 * np.std(b)), 3)})}


@stage("localize_sensor_frames", inputs={"session": "sensor-readings", "calibration": "array"}, outputs={"tracks": "array"},
       params=SensorLocalizationParams, version="1")
def localize_sensor_frames(*, session: pa.Table, calibration: dict, params: SensorLocalizationParams,
                           ctx: StageContext) -> dict:
    """The task's frames of a sensor session localized with the session's calibration and
    aligned frame to frame (``capture.sensors.localize_sequence``), with each frame's fit
    residual."""
    from pdbv.capture.sensors import SensorCalibration, fit_residuals, localize_sequence

    start, stop = ctx.frames or (0, int(ctx.input_metadata["session"]["frames"]))
    parsed = _sensor_session(session, ctx, (start, stop))
    cal = SensorCalibration.from_arrays(calibration)
    tracks = localize_sequence(parsed.readings, params, calibration=cal,
                               progress=lambda done, total: ctx.progress(done, total, "frames localized"))
    corrected = cal.apply(parsed.readings) if params.calibrate_gains else parsed.readings
    residual = fit_residuals(corrected, tracks)
    return {"tracks": Output({"frames": np.arange(start, stop), "positions": tracks, "residual_m": residual},
                             {"frames": [start, stop], "sensors": len(parsed.sensors),
                              "mean_residual_m": round(float(np.nanmean(residual)), 5)})}


@stage("assemble_sensor_tracks", inputs={"session": "sensor-readings", "tracks": "list[array]"},
       outputs={"table": "table", "report": "report"}, version="1")
def assemble_sensor_tracks(*, session: pa.Table, tracks: list, params: None, ctx: StageContext) -> dict:
    """One session's localized pieces joined into one track per mote
    (``capture.sensors.join_pieces``) and stood upright where the motes name joints
    (``upright_tracks``): the table ``sensor_tracks`` (frame, sensor, name, x, y, z metres,
    the frame's fit residual, and for a simulated session its error to the truth after a
    similarity transform) and a picture."""
    from pdbv.capture.errors import CaptureError
    from pdbv.capture.report import sensor_tracks_png
    from pdbv.capture.sensors import alignment_errors, join_pieces, upright_tracks

    meta = ctx.input_metadata["session"]
    pieces = sorted(tracks, key=lambda t: int(t["frames"][0]) if len(t["frames"]) else 0)
    positions = join_pieces([p["positions"] for p in pieces])
    residual = np.concatenate([p["residual_m"] for p in pieces])
    frames = np.concatenate([p["frames"] for p in pieces])
    if not np.array_equal(frames, np.arange(int(meta["frames"]))):
        raise ValueError(f"the localized pieces cover frames {frames[:1]}..{frames[-1:]} of {meta['frames']}, "
                         "not each frame once")
    from pdbv.ingest.sensor_session import sensor_session_header

    names, frame_rate, truth = sensor_session_header(session, ctx.input_names["session"], with_truth=True)
    warnings = []
    try:
        positions, info = upright_tracks(positions, names)
        if not info["facing_known"]:
            warnings.append("no limb motes (ankles and toes, hips, knees and ankles, or shoulders, elbows and "
                            "wrists) say which way the body faces: the tracks may be the body's mirror image")
    except CaptureError as exc:
        info = {"mirrored": False, "facing_known": False}
        warnings.append(f"tracks left as localized: {exc}")
    error = None
    if truth is not None:
        error = alignment_errors(positions, truth)
    t, n = positions.shape[:2]
    columns = {
        "frame": pa.array(np.repeat(frames, n), pa.int32()),
        "sensor": pa.array(np.tile(np.arange(n), t), pa.int16()),
        "name": pa.DictionaryArray.from_arrays(pa.array(np.tile(np.arange(n, dtype=np.int16), t)), pa.array(names)),
        "x": pa.array(positions[..., 0].ravel()), "y": pa.array(positions[..., 1].ravel()),
        "z": pa.array(positions[..., 2].ravel()),
        "residual_m": pa.array(np.repeat(residual, n)),
    }
    if error is not None:
        columns["error_m"] = pa.array(np.repeat(error, n))
    k = t // 2
    png = sensor_tracks_png(positions, names, residual, k, error,
                            f"{ctx.member}: {n} motes, {t} frames, fit residual {100 * np.nanmean(residual):.1f} cm"
                            + ("" if error is None else f", error {100 * error.mean():.2f} cm"))
    out_meta = {"table": "sensor_tracks", "frames": t, "sensors": n, "frame_rate": frame_rate,
                "mean_residual_m": round(float(np.nanmean(residual)), 5), "mirrored": info["mirrored"],
                "facing_known": info["facing_known"], "sensor_names": names, "warnings": warnings}
    if error is not None:
        out_meta["error_m"] = round(float(error.mean()), 5)
    return {"table": Output(pa.table(columns), out_meta),
            "report": Output(png, {"frame": int(frames[k])}, media_type="image/png")}


@stage("motion_from_sensor_tracks", inputs={"tracks": "table"}, outputs={"motion": "motion"}, version="1")
def sensor_tracks_motion(*, tracks: pa.Table, params: None, ctx: StageContext) -> dict:
    """A motion from the tracks of motes on joints (``capture.sensors.motion_from_sensor_tracks``:
    the body model's joints that have a mote, bones at their median length), BVH-exportable
    and imitable like any other. Body-worn motes see only each other: the motion stays in
    place (no travel, no turning), as on a treadmill."""
    from pdbv.capture.sensors import motion_from_sensor_tracks

    meta = ctx.input_metadata["tracks"]
    names = list(meta["sensor_names"])
    t, n = int(meta["frames"]), len(names)
    xyz = np.stack([tracks.column(c).to_numpy() for c in ("x", "y", "z")], axis=-1).reshape(t, n, 3)
    motion, joints = motion_from_sensor_tracks(xyz, names, float(meta["frame_rate"]))
    motion.metadata["source_tracks"] = ctx.input_names["tracks"]
    return {"motion": Output(motion, {"frames": t, "frame_rate": motion.frame_rate, "joints": joints})}
