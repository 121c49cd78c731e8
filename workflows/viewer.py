"""Artifacts as a Rerun recording (``pdbv view``): motions, capture sessions, silhouettes,
volumes, skeleton curves and rollouts, on one timeline.

Every artifact goes under ``world/<dataset>/<name>`` on the timeline ``time`` (seconds from
each artifact's first frame), so a session, its volumes, their skeleton curves and the
motion tracked from them play together. The world is Y-up unless a session says otherwise
(rerun's ``ViewCoordinates``). Plain data in, rerun log calls out: nothing here reads the
catalog but :func:`record_artifacts`.
"""

from __future__ import annotations

import re
import socket
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from .errors import WorkflowError

TIMELINE = "time"
# Rerun's own default: a viewer a user opened by hand listens here.
VIEWER_PORT = 9876
# What `pdbv view` can show, by artifact kind.
VIEWABLE = ("motion", "synthesis", "capture-session", "volume-sequence", "skeleton-curves", "rollout", "array")
# Skeleton-curve node kinds, coloured as the curve pictures colour them.
NODE_COLOURS = {"root": (220, 40, 40), "branch": (40, 120, 220), "leaf": (40, 170, 60), "inner": (150, 150, 150)}


def entity_path(dataset: str, name: str) -> str:
    """Where an artifact goes in the recording: ``world/<dataset>/<name>``, with a frame
    batch's range (``take+f00000-00030.curves``) left out of the name, so that the batches of
    one take follow each other on one entity rather than the last frame of each staying in view."""
    return f"world/{dataset}/{_BATCH.sub('', name)}"


_BATCH = re.compile(r"\+f\d+-\d+")


def _at(rec, seconds: float) -> None:
    rec.set_time(TIMELINE, duration=float(seconds))


def log_motion(rec, motion, path: str) -> int:
    """A motion's skeleton over time: joints as points, bones as line strips (child to parent,
    and to each end site). Returns the frames logged."""
    import rerun as rr

    positions = motion.joint_positions()
    ends = motion.end_site_positions()
    parents = np.asarray(motion.skeleton.parents)
    bones = [(j, int(p)) for j, p in enumerate(parents) if p >= 0]
    end_parents = [e.parent for e in motion.skeleton.end_sites]
    names = list(motion.skeleton.names)
    rec.log(f"{path}/joints", rr.Points3D.from_fields(labels=names), static=True)
    for k, t in enumerate(motion.times):
        _at(rec, t)
        strips = [positions[k, [j, p]] for j, p in bones] + [np.stack([positions[k, p], ends[k, e]])
                                                              for e, p in enumerate(end_parents)]
        rec.log(f"{path}/joints", rr.Points3D(positions[k], radii=0.015))
        rec.log(f"{path}/bones", rr.LineStrips3D(strips, radii=0.008))
    return len(positions)


def log_capture_session(rec, session, path: str) -> int:
    """A capture session: each camera as a pinhole with its pose (OpenCV axes) and
    intrinsics, and its image at every frame (compressed images as they are stored). Returns
    the frames logged."""
    import rerun as rr

    for name, camera in session.cameras.items():
        pose = camera.rig_from_camera
        rec.log(f"{path}/{name}", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]), static=True)
        rec.log(f"{path}/{name}", rr.Pinhole(image_from_camera=camera.K, resolution=[camera.width, camera.height],
                                             camera_xyz=rr.ViewCoordinates.RDF), static=True)
    for k, t in enumerate(session.frame_times):
        _at(rec, t)
        for name in session.cameras:
            encoded = session.encoded_image(k, name)
            if encoded is not None:
                data, media_type = encoded
                rec.log(f"{path}/{name}/image", rr.EncodedImage(contents=data, media_type=media_type))
            else:
                rec.log(f"{path}/{name}/image", rr.Image(session.image(k, name)))
    return session.n_frames


def log_silhouettes(rec, arrays, path: str) -> int:
    """Bit-packed silhouettes (an ``extract_silhouettes`` output) as segmentation images
    under each camera of ``path`` (1: foreground). Returns the frames logged."""
    import rerun as rr

    from pdbv.capture.silhouettes import unpack_masks

    width = int(arrays["width"])
    cameras = [str(c) for c in arrays["cameras"]]
    for k, t in enumerate(arrays["times"]):
        _at(rec, t)
        masks = unpack_masks(arrays["masks"][k], width)
        for c, name in enumerate(cameras):
            rec.log(f"{path}/{name}/silhouette", rr.SegmentationImage(masks[c].astype(np.uint8)))
    return len(arrays["times"])


def log_volumes(rec, sequence, path: str) -> int:
    """A volume sequence's occupied voxel centres as points, every frame. Returns the frames logged."""
    import rerun as rr

    from pdbv.capture.carving import occupied_points

    half = sequence.grid.voxel_size / 2
    for k, t in enumerate(sequence.times):
        _at(rec, t)
        rec.log(path, rr.Points3D(occupied_points(sequence.occupancy[k], sequence.grid), radii=half,
                                  colors=(200, 170, 120)))
    return len(sequence.times)


def log_skeleton_curves(rec, table, path: str) -> int:
    """Skeleton curves (one row per node, as ``skeleton_curves`` stores them): nodes as points
    coloured by kind (root, branch, leaf, inner) and edges to their parents. Returns the
    frames logged."""
    import rerun as rr

    from pdbv.capture.nss import SkeletonCurve

    frames = np.asarray(table.column("frame"))
    times = np.asarray(table.column("time"))
    kinds = np.asarray(table.column("kind").to_pylist(), dtype=object)
    rec.log(path, rr.AnnotationContext([(i, kind, colour) for i, (kind, colour) in enumerate(NODE_COLOURS.items())]),
            static=True)
    class_of = {kind: i for i, kind in enumerate(NODE_COLOURS)}
    logged = 0
    for frame in np.unique(frames):
        rows = np.flatnonzero(frames == frame)
        curve = SkeletonCurve.from_table(table.take(rows))
        _at(rec, times[rows[0]])
        edges = [curve.points[[i, p]] for i, p in enumerate(curve.parents) if p >= 0]
        rec.log(f"{path}/nodes", rr.Points3D(curve.points, class_ids=[class_of.get(k, 3) for k in kinds[rows]],
                                             radii=0.012))
        rec.log(f"{path}/edges", rr.LineStrips3D(edges, radii=0.005, colors=(60, 60, 60)))
        logged += 1
    return logged


def log_rollout(rec, table, path: str) -> int:
    """A humanoid rollout's links (positions per frame, Y-up as simulated) as points joined
    along the humanoid's tree. Returns the frames logged."""
    import rerun as rr

    from pdbv.synthesize.humanoid import LINK_PARENTS

    links = [c[:-3] for c in table.column_names if c.endswith(".px")]
    xyz = np.stack([np.stack([np.asarray(table.column(f"{n}.p{a}")) for a in "xyz"], axis=-1) for n in links], axis=1)
    bones = [(links.index(child), links.index(parent)) for child, parent in LINK_PARENTS.items()
             if child in links and parent in links]
    for k, t in enumerate(np.asarray(table.column("time"))):
        _at(rec, t)
        rec.log(f"{path}/links", rr.Points3D(xyz[k], radii=0.02, colors=(90, 90, 220)))
        rec.log(f"{path}/bones", rr.LineStrips3D([xyz[k, [c, p]] for c, p in bones], radii=0.01,
                                                 colors=(90, 90, 220)))
    return len(xyz)


class ViewerError(WorkflowError):
    """No Rerun viewer to send a recording to: none listens at the URL given, or the one
    started exited or did not listen in time."""


def viewer_url(port: int = VIEWER_PORT, host: str = "127.0.0.1") -> str:
    """The gRPC URL a Rerun viewer listening on ``host:port`` takes recordings at."""
    return f"rerun+http://{host}:{port}/relay"


def viewer_address(url: str) -> tuple[str, int]:
    """``(host, port)`` of a Rerun viewer URL (``rerun://``, ``rerun+http://`` or
    ``rerun+https://``, path ``/relay`` or ``/proxy``); :class:`ViewerError` for anything else."""
    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname \
            or parts.path.rstrip("/") not in ("/relay", "/proxy"):
        raise ViewerError(f"{url!r} is not a Rerun viewer URL; one looks like {viewer_url()}")
    return parts.hostname, port or (443 if parts.scheme == "rerun+https" else VIEWER_PORT)


def _listening(host: str, port: int, timeout: float = 1.0) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def open_viewer(executable: str, port: int = VIEWER_PORT, timeout: float = 30.0) -> str:
    """The URL of a Rerun viewer on this machine's ``port``: the one already listening
    there, or ``executable`` (rerun-sdk's ``rerun`` command) started for it.

    The viewer started outlives this process and writes nothing to its output: it gets a
    session of its own and ``/dev/null`` for stdin, stdout and stderr, so a pipe reading
    ``pdbv view``'s output ends when ``pdbv`` does, not when the window is closed.

    Raises :class:`ViewerError` if the viewer exits, or does not listen within ``timeout``
    seconds.
    """
    if _listening("127.0.0.1", port):
        return viewer_url(port)
    viewer = subprocess.Popen([executable, "--port", str(port), "--expect-data-soon"], stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + timeout
    while not _listening("127.0.0.1", port, timeout=0.2):
        if viewer.poll() is not None:
            raise ViewerError(f"the Rerun viewer {executable} exited with status {viewer.returncode} before "
                              f"it listened on port {port}; write a recording instead with -o FILE.rrd")
        if time.monotonic() > deadline:
            raise ViewerError(f"the Rerun viewer {executable} did not listen on port {port} within {timeout:g} s")
        time.sleep(0.1)
    return viewer_url(port)


def viewable_artifacts(cat, refs: Sequence[str]) -> list:
    """The artifacts ``refs`` from catalog ``cat``; :class:`~pdbv.catalog.CatalogError` for one
    rerun cannot show (a picture, a vocabulary table)."""
    from pdbv.catalog import CatalogError

    arts = [cat.get(ref) for ref in refs]
    for art in arts:
        if art.kind not in VIEWABLE:
            raise CatalogError(f"{art.ref} is a {art.kind}; pdbv view shows {', '.join(VIEWABLE)}")
    return arts


def record_artifacts(cat, refs: Sequence[str], output: str | Path | None = None, url: str | None = None,
                     application_id: str = "pdbv") -> dict:
    """Log the artifacts ``refs`` to one Rerun recording: written to ``output`` (.rrd), or
    sent to the Rerun viewer at ``url`` (:func:`viewer_url`, :func:`open_viewer`).
    Returns per artifact what was logged:
    ``{ref: {"kind", "path", "frames"}}``.

    Raises :class:`~pdbv.catalog.CatalogError` for an artifact rerun cannot show (a picture, a
    vocabulary table), and :class:`ViewerError` when nothing listens at ``url``, before
    anything is written or sent.
    """
    import rerun as rr

    from pdbv.catalog import CatalogError
    from pdbv.ingest import read_session, table_to_motion

    from .codecs import codec

    arts = viewable_artifacts(cat, refs)
    if url is not None and not _listening(*viewer_address(url), timeout=5.0):
        # rerun's own sink would drop the data without a word.
        raise ViewerError(f"no Rerun viewer is listening at {url}")
    rec = rr.RecordingStream(application_id, recording_id=" ".join(a.ref for a in arts))
    # One timeline: the wall clock of the logging says nothing about the motion.
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    if output is not None:
        rec.save(str(output))
    elif url is not None:
        rec.connect_grpc(url)
    up = "y"
    logged: dict = {}
    for art in arts:
        path = entity_path(art.dataset, art.name)
        data = cat.get_bytes(art)
        if art.kind in ("motion", "synthesis"):
            frames = log_motion(rec, table_to_motion(cat.read_table(art)), path)
        elif art.kind == "capture-session":
            session = read_session(data, source=art.ref)
            up = session.metadata.get("up_axis", up)
            frames = log_capture_session(rec, session, path)
        elif art.kind == "volume-sequence":
            from pdbv.capture.carving import VolumeSequence

            frames = log_volumes(rec, VolumeSequence.from_arrays(codec(art.kind).decode(data)), path)
        elif art.kind == "skeleton-curves":
            frames = log_skeleton_curves(rec, cat.read_table(art), path)
        elif art.kind == "rollout":
            frames = log_rollout(rec, cat.read_table(art), path)
        else:  # an array: silhouettes are the arrays rerun can show
            arrays = codec(art.kind).decode(data)
            if not {"masks", "width", "cameras", "times"} <= set(arrays):
                raise CatalogError(f"{art.ref} is an array but not silhouettes; pdbv view shows silhouette arrays")
            # Under the session's cameras, where the images are, when the session is viewed too.
            path = next((entity_path(a.dataset, a.name) for a in arts if a.kind == "capture-session"), path)
            frames = log_silhouettes(rec, arrays, path)
        logged[art.ref] = {"kind": art.kind, "path": path, "frames": frames}
    coordinates = {"x": rr.ViewCoordinates.RIGHT_HAND_X_UP, "y": rr.ViewCoordinates.RIGHT_HAND_Y_UP,
                   "z": rr.ViewCoordinates.RIGHT_HAND_Z_UP}
    rec.log("world", coordinates.get(str(up), rr.ViewCoordinates.RIGHT_HAND_Y_UP), static=True)
    rec.flush()
    rec.disconnect()
    return logged
