"""Reading capture-session MCAP files (the format is in :mod:`.session`): every record
checked, every problem a typed :class:`~.errors.SessionError` naming the file and place."""

from __future__ import annotations

import io
import json
import math
import struct

import numpy as np

from .camera import Camera
from .errors import (
    MissingCalibrationError,
    SessionCorruptError,
    SessionError,
    SessionMismatchError,
    SessionTruncatedError,
    UnknownEncodingError,
)
from .session import (
    COMPRESSED_FORMATS,
    DISTORTION_MODELS,
    MAX_FRAME_RATE_HZ,
    MAX_IMAGE_SIDE,
    MAX_LOG_TIME_NS,
    MAX_RIG_EXTENT_M,
    METADATA_NAME,
    RAW_ENCODINGS,
    RIG_FRAME,
    SCHEMAS,
    TF_TOPIC,
    CaptureSession,
    _Image,
    background_topic,
    calibration_topic,
)


def read_session(data: bytes, source: str = "<session>", sync_tolerance: float | None = None) -> CaptureSession:
    """Parse and validate a capture-session MCAP (see the module docstring).

    Parameters
    ----------
    data : bytes
        The whole MCAP file.
    source : str
        Its name, for error messages.
    sync_tolerance : float, optional
        Seconds within which one frame set's images must lie; default a quarter of the frame
        period.

    Raises
    ------
    SessionError
        A subclass naming the file and place: truncated, corrupt (CRC, bad records),
        missing calibration, unknown encoding, sizes or time stamps that do not match.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    if not data.startswith(b"\x89MCAP"):
        raise SessionCorruptError("not an MCAP file (bad magic)", source=source, offset=0)
    buf = io.BytesIO(data)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: dict[str, str] = {}
    messages = _SessionMessages(source)
    n_message = 0
    last = "the start of the file"
    try:
        for record in StreamReader(buf, validate_crcs=True, record_size_limit=len(data) - buf.tell()).records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                metadata = dict(record.metadata)
            elif isinstance(record, Message):
                n_message += 1
                channel = channels.get(record.channel_id)
                if channel is None:
                    raise SessionCorruptError(f"message {n_message} refers to unknown channel {record.channel_id}",
                                              source=source, offset=buf.tell())
                where = f"message {n_message} on {channel.topic} at log time {record.log_time} ns"
                last = where
                if record.log_time >= MAX_LOG_TIME_NS:
                    raise SessionCorruptError(f"{where}: log time is not below 2^63 ns (year 2262)",
                                              source=source, offset=buf.tell())
                messages.take(record, channel, schemas.get(channel.schema_id), where)
    except SessionError:
        raise
    except (McapError, EOFError, struct.error) as exc:
        name = type(exc).__name__
        # A record longer than what is left of the file is a cut-off file, as is an early end.
        cls = SessionTruncatedError if name in ("EndOfFile", "RecordLengthLimitExceeded") \
            or isinstance(exc, (EOFError, struct.error)) else SessionCorruptError
        raise cls(f"{name}: {exc} (after {last})", source=source, offset=buf.tell()) from None
    except Exception as exc:  # a hostile record can break the mcap parser in other ways
        raise SessionCorruptError(f"unreadable record after {last}: {type(exc).__name__}: {exc}", source=source,
                                  offset=buf.tell()) from None
    return _assemble(source, metadata, messages, sync_tolerance)


class _SessionMessages:
    """What the messages of a session file say, gathered as they are read: images and
    background images per camera, the earliest calibration and the latest rig pose of each."""

    def __init__(self, source: str):
        self.source = source
        self.images: dict[str, list[_Image]] = {}
        self.backgrounds: dict[str, list[_Image]] = {}
        self.calibrations: dict[str, tuple[int, object]] = {}
        self.transforms: dict[str, tuple[int, object]] = {}

    def take(self, record, channel, schema, where: str) -> None:
        """One message: decoded by its schema and filed by its topic; other topics are ignored."""
        msg = self._decoded(record, channel, schema, where)
        if msg is None:
            return
        name = schema.name
        if name == "foxglove.FrameTransform":
            self._transform(record.log_time, msg)
            return
        parts = channel.topic.strip("/").split("/")
        if len(parts) != 3 or parts[0] != "cameras":
            return
        camera, what = parts[1], parts[2]
        if name == "foxglove.CameraCalibration":
            if what != "calibration":
                raise SessionMismatchError(f"{where}: a calibration on an image topic", source=self.source)
            known = self.calibrations.get(camera)  # the earliest by log time, whatever the file order
            if known is None or record.log_time < known[0]:
                self.calibrations[camera] = (record.log_time, msg)
        elif what in ("image", "background"):
            image = (self._compressed if name == "foxglove.CompressedImage" else self._raw)(record.log_time, msg, where)
            (self.images if what == "image" else self.backgrounds).setdefault(camera, []).append(image)

    def _decoded(self, record, channel, schema, where: str):
        from google.protobuf.message import DecodeError

        name = schema.name if schema is not None else ""
        if schema is None or schema.encoding != "protobuf" or name not in SCHEMAS:
            if channel.topic.startswith("/cameras/") or channel.topic == TF_TOPIC:
                raise UnknownEncodingError(f"{where}: schema {name or '?'!r} ({getattr(schema, 'encoding', '?')}) is "
                                           f"not one of {', '.join(SCHEMAS)} in protobuf", source=self.source)
            return None  # other topics (audio, notes, ...) are not ours to judge
        msg = _message_class(name)()
        try:
            msg.ParseFromString(record.data)
        except DecodeError as exc:
            raise SessionCorruptError(f"{where}: {name} does not parse: {exc}", source=self.source) from None
        return msg

    def _transform(self, log_time: int, msg) -> None:
        # Files need not be in log-time order (other recorders): the latest pose by log time
        # wins, as it would when played back in order.
        if msg.parent_frame_id == RIG_FRAME:
            known = self.transforms.get(msg.child_frame_id)
            if known is None or log_time >= known[0]:
                self.transforms[msg.child_frame_id] = (log_time, msg)

    def _check_size(self, width: int, height: int, where: str) -> None:
        if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
            raise SessionCorruptError(f"{where}: a {width}x{height} image (each side must be 1 to "
                                      f"{MAX_IMAGE_SIDE} pixels)", source=self.source)

    def _compressed(self, log_time: int, msg, where: str) -> _Image:
        fmt = msg.format.lower()
        if fmt not in COMPRESSED_FORMATS:
            raise UnknownEncodingError(f"{where}: image format {msg.format[:40]!r} (expected one of "
                                       f"{', '.join(COMPRESSED_FORMATS)})", source=self.source)
        width, height = _compressed_size(msg.data, fmt, where, self.source)
        self._check_size(width, height, where)
        return _Image(log_time, "foxglove.CompressedImage", fmt, bytes(msg.data), width, height, where)

    def _raw(self, log_time: int, msg, where: str) -> _Image:
        if msg.encoding not in RAW_ENCODINGS:
            raise UnknownEncodingError(f"{where}: raw image encoding {msg.encoding[:40]!r} (expected one of "
                                       f"{', '.join(RAW_ENCODINGS)})", source=self.source)
        self._check_size(msg.width, msg.height, where)
        if msg.step < msg.width * RAW_ENCODINGS[msg.encoding] or len(msg.data) < msg.step * msg.height:
            raise SessionCorruptError(f"{where}: {len(msg.data)} bytes of data for a {msg.width}x{msg.height} "
                                      f"{msg.encoding} image with step {msg.step}", source=self.source)
        return _Image(log_time, "foxglove.RawImage", msg.encoding, bytes(msg.data[: msg.step * msg.height]),
                      msg.width, msg.height, where)


def _message_class(schema_name: str):
    import importlib

    short = schema_name.split(".", 1)[1]
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short)


def _compressed_size(data: bytes, fmt: str, where: str, source: str) -> tuple[int, int]:
    """Width and height from a PNG or JPEG header, without decoding the image."""
    if fmt == "png":
        if len(data) < 24 or data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
            raise SessionCorruptError(f"{where}: not a PNG image", source=source)
        width, height = struct.unpack(">II", data[16:24])
        return width, height
    i = 2
    if data[:2] != b"\xff\xd8":
        raise SessionCorruptError(f"{where}: not a JPEG image", source=source)
    while i + 9 < len(data):
        if data[i] != 0xFF:
            i += 1
            continue
        marker = data[i + 1]
        if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF):
            height, width = struct.unpack(">HH", data[i + 5:i + 9])
            return width, height
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2:i + 4])
        i += 2 + length
    raise SessionCorruptError(f"{where}: JPEG image without a frame header", source=source)


def _camera_from_messages(name: str, calib, tf, source: str) -> Camera:
    model = calib.distortion_model
    if model not in DISTORTION_MODELS:
        raise UnknownEncodingError(f"camera {name}: distortion model {model[:40]!r} (expected one of "
                                   f"{', '.join(m for m in DISTORTION_MODELS if m)} or none)", source=source)
    if len(calib.K) != 9 or (len(calib.P) not in (0, 12)) or (len(calib.R) not in (0, 9)):
        raise SessionCorruptError(f"camera {name}: calibration K/R/P have {len(calib.K)}/{len(calib.R)}/"
                                  f"{len(calib.P)} values (expected 9/9/12)", source=source)
    K = np.asarray(calib.K, dtype=np.float64).reshape(3, 3)
    if not all(np.isfinite(np.asarray(v, dtype=np.float64)).all() for v in (calib.D, calib.R, calib.P)):
        raise SessionCorruptError(f"camera {name}: calibration D/R/P hold NaN or infinite values", source=source)
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 or calib.width <= 0 or calib.height <= 0:
        raise SessionCorruptError(f"camera {name}: calibration has a non-positive focal length or image size",
                                  source=source)
    if calib.width > MAX_IMAGE_SIDE or calib.height > MAX_IMAGE_SIDE:
        raise SessionCorruptError(f"camera {name}: calibration image size {calib.width}x{calib.height} "
                                  f"(each side at most {MAX_IMAGE_SIDE} pixels)", source=source)
    if DISTORTION_MODELS[model] and len(calib.D) < DISTORTION_MODELS[model]:
        raise SessionCorruptError(f"camera {name}: distortion model {model} needs {DISTORTION_MODELS[model]} "
                                  f"coefficients, the calibration has {len(calib.D)}", source=source)
    pose = np.eye(4)
    if tf is None:
        raise MissingCalibrationError(f"camera {name}: no FrameTransform {RIG_FRAME} -> {name} on {TF_TOPIC} "
                                      "(the camera's pose in the rig)", source=source)
    q = np.array([tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w])
    with np.errstate(over="ignore"):
        norm = float(np.linalg.norm(q))
    if not np.isfinite(q).all() or not np.isfinite(norm) or norm < 1e-9:
        raise SessionCorruptError(f"camera {name}: the rig -> camera rotation is not a rotation", source=source)
    from scipy.spatial.transform import Rotation

    pose[:3, :3] = Rotation.from_quat(q / norm).as_matrix()
    translation = np.array([tf.translation.x, tf.translation.y, tf.translation.z])
    if not np.isfinite(translation).all() or np.abs(translation).max() > MAX_RIG_EXTENT_M:
        raise SessionCorruptError(f"camera {name}: the rig -> camera translation {translation.tolist()} is not "
                                  f"finite or lies over {MAX_RIG_EXTENT_M:g} m away", source=source)
    pose[:3, 3] = translation
    return Camera(name, int(calib.width), int(calib.height), K, list(calib.D), model,
                  list(calib.R) if len(calib.R) == 9 else np.eye(3), list(calib.P) if len(calib.P) == 12 else None, pose)


def _check_metadata(metadata: dict, source: str) -> None:
    """The ``pdbv.session`` fields that later steps compute with, checked once here."""
    rate = metadata.get("frame_rate")
    if rate is not None:
        try:
            value = float(rate)
        except ValueError:
            value = float("nan")
        if not (math.isfinite(value) and 1e-3 <= value <= MAX_FRAME_RATE_HZ):
            raise SessionCorruptError(f"metadata frame_rate={rate[:40]!r} is not a frame rate (a number of Hz "
                                      f"from 0.001 to {MAX_FRAME_RATE_HZ:g})", source=source)
    volume = metadata.get("capture_volume")
    if volume is not None:
        try:
            box = np.asarray(json.loads(volume), dtype=np.float64)
            ok = box.shape == (2, 3) and np.isfinite(box).all() and (box[0] < box[1]).all()
        except (ValueError, TypeError, OverflowError, RecursionError):
            ok = False
        if not ok:
            raise SessionCorruptError(f"metadata capture_volume={volume[:60]!r} is not "
                                      "[[xmin, ymin, zmin], [xmax, ymax, zmax]] with min < max", source=source)
    until = metadata.get("background_until_ns")
    if until is not None and not (until.isascii() and until.isdigit() and int(until) < MAX_LOG_TIME_NS):
        raise SessionCorruptError(f"metadata background_until_ns={until[:40]!r} is not a time in ns "
                                  "(an integer from 0 to 2^63)", source=source)
    for key, value in metadata.items():
        if len(value) > 10_000:
            raise SessionCorruptError(f"metadata {key[:40]!r} holds {len(value)} characters (at most 10,000)",
                                      source=source)


def _assemble(source: str, metadata: dict, messages: _SessionMessages, sync_tolerance: float | None) -> CaptureSession:
    images, backgrounds = messages.images, messages.backgrounds
    calibrations, transforms = messages.calibrations, messages.transforms
    _check_metadata(metadata, source)
    if sync_tolerance is not None and not (math.isfinite(sync_tolerance) and sync_tolerance > 0):
        raise SessionError(f"sync_tolerance must be a positive number of seconds, got {sync_tolerance!r}")
    if not images:
        raise SessionMismatchError("no camera images (topics /cameras/<camera>/image)", source=source)
    cameras = {}
    for name in sorted(images):
        if name not in calibrations:
            raise MissingCalibrationError(f"camera {name} has images but no foxglove.CameraCalibration on "
                                          f"{calibration_topic(name)}", source=source)
        pose = transforms.get(name)
        cameras[name] = _camera_from_messages(name, calibrations[name][1], pose[1] if pose else None, source)
    for ims in [*images.values(), *backgrounds.values()]:  # log-time order, whatever the file order
        ims.sort(key=lambda im: im.log_time)
    for name, cam in cameras.items():
        for im in images[name] + backgrounds.get(name, []):
            if (im.width, im.height) != (cam.width, cam.height):
                raise SessionMismatchError(f"{im.where}: image is {im.width}x{im.height}, "
                                           f"the calibration says {cam.width}x{cam.height}", source=source)
        times = np.array([im.log_time for im in images[name]], dtype=np.int64)
        bad = np.flatnonzero(np.diff(times) <= 0)
        if bad.size:
            im = images[name][bad[0] + 1]
            raise SessionMismatchError(f"{im.where}: time stamp does not increase (previous "
                                       f"image at {times[bad[0]]} ns)", source=source)
    until = metadata.get("background_until_ns")
    if until is not None:
        until_ns = int(until)
        for name in cameras:
            early = [im for im in images[name] if im.log_time < until_ns]
            backgrounds.setdefault(name, []).extend(early)
            images[name] = [im for im in images[name] if im.log_time >= until_ns]
    missing_bg = [n for n in cameras if not backgrounds.get(n)]
    if missing_bg:
        raise MissingCalibrationError(f"camera(s) {', '.join(missing_bg)} have no background frames "
                                      f"({background_topic(missing_bg[0])}, or metadata background_until_ns)",
                                      source=source)
    frames, gaps, tol = _frame_sets(images, metadata, sync_tolerance, source)
    if not frames:
        raise SessionMismatchError("no complete frame set (every camera within the sync tolerance)", source=source)
    t0 = min(im.log_time for im in frames[0].values())
    frame_times = np.array([np.median([im.log_time for im in f.values()]) - t0 for f in frames]) / 1e9
    return CaptureSession(source, cameras, frame_times, metadata, gaps, tol, frames, backgrounds)


def _frame_sets(images: dict, metadata: dict, sync_tolerance: float | None, source: str):
    names = sorted(images)
    if sync_tolerance is None:
        rate = metadata.get("frame_rate")
        if rate is not None:
            try:
                period = 1.0 / float(rate)
            except (ValueError, ZeroDivisionError):
                raise SessionCorruptError(f"metadata frame_rate={rate!r} is not a positive number", source=source) from None
        else:
            diffs = np.diff([im.log_time for im in images[names[0]]]) / 1e9
            period = float(np.median(diffs)) if diffs.size else 1.0
        sync_tolerance = 0.25 * period
    tol_ns = int(round(sync_tolerance * 1e9))
    events = sorted((im.log_time, name, im) for name in names for im in images[name])
    frames, gaps = [], []
    current: dict = {}
    start = None
    for t, name, im in events:
        if start is not None and (t - start > tol_ns or name in current):
            (frames if len(current) == len(names) else gaps).append(current)
            current, start = {}, None
        if start is None:
            start = t
        current[name] = im
    if current:
        (frames if len(current) == len(names) else gaps).append(current)
    t0 = events[0][0]
    gap_list = [{"time_s": round((min(im.log_time for im in g.values()) - t0) / 1e9, 6),
                 "missing": [n for n in names if n not in g]} for g in gaps]
    return frames, gap_list, float(sync_tolerance)


