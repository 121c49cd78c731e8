"""Multi-camera capture sessions as MCAP files: the format, a reader that validates, a writer.

The session format (protobuf messages of the official Foxglove schemas):

- per camera ``C`` a topic ``/cameras/C/image`` of ``foxglove.CompressedImage`` (``jpeg`` or
  ``png``) or ``foxglove.RawImage`` (``rgb8``, ``bgr8``, ``mono8``), log time = exposure time;
- per camera a ``foxglove.CameraCalibration`` on ``/cameras/C/calibration`` (``frame_id`` = C;
  K, D, R, P, width, height, distortion model ``plumb_bob`` / ``rational_polynomial``, or
  empty for none), logged before or with its first image;
- ``foxglove.FrameTransform`` messages on ``/tf``: ``rig`` -> C, the camera's pose in the rig
  frame (OpenCV optical axes: x right, y down, z forward);
- background frames: images on ``/cameras/C/background``, or camera images logged before the
  ``background_until_ns`` time given in the metadata;
- an MCAP Metadata record ``pdbv.session``: ``subject``, ``rig``, ``frame_rate`` (Hz),
  ``units`` (of the rig frame, ``m``), optionally ``up_axis``, ``capture_volume`` (JSON
  ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` in the rig frame), ``background_until_ns``.

:func:`read_session` checks CRCs, that every camera has a calibration and that its images
have the calibrated size, that time stamps increase per camera and that the frame sets are
complete within a sync tolerance (incomplete sets are reported as gaps and left out).
Every problem is a typed :class:`~ingest.errors.SessionError` naming the file and the place
(message number, topic, log time or byte offset).
"""

from __future__ import annotations

import io
import json
import math
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from .errors import (
    MissingCalibrationError,
    SessionCorruptError,
    SessionError,
    SessionMismatchError,
    SessionTruncatedError,
    UnknownEncodingError,
)

METADATA_NAME = "pdbv.session"
MAX_LOG_TIME_NS = 2 ** 63  # int64 nanoseconds, as the rest of the pipeline holds times
MAX_FRAME_RATE_HZ = 100_000.0
MAX_IMAGE_SIDE = 1 << 15  # pixels; a header claiming more is refused before any decode
MAX_RIG_EXTENT_M = 1e4    # a camera further from the rig origin is a broken pose, not a rig
TF_TOPIC = "/tf"
RIG_FRAME = "rig"
DISTORTION_MODELS = {"": 0, "none": 0, "plumb_bob": 5, "rational_polynomial": 8}
COMPRESSED_FORMATS = ("jpeg", "png")
RAW_ENCODINGS = {"rgb8": 3, "bgr8": 3, "mono8": 1}
_SCHEMAS = ("foxglove.CompressedImage", "foxglove.RawImage", "foxglove.CameraCalibration", "foxglove.FrameTransform")


def image_topic(camera: str) -> str:
    return f"/cameras/{camera}/image"


def background_topic(camera: str) -> str:
    return f"/cameras/{camera}/background"


def calibration_topic(camera: str) -> str:
    return f"/cameras/{camera}/calibration"


@dataclass
class Camera:
    """A calibrated pinhole camera.

    Attributes
    ----------
    name : str
    width, height : int
        Image size in pixels.
    K : ndarray (3, 3)
        Intrinsics.
    D : ndarray (n,)
        Distortion coefficients of ``distortion_model`` (OpenCV order: k1, k2, p1, p2, k3, ...).
    distortion_model : str
        ``plumb_bob``, ``rational_polynomial`` or ``""`` (none).
    R : ndarray (3, 3)
        Rectification (identity for a single camera).
    P : ndarray (3, 4)
        Projection of the rectified image.
    rig_from_camera : ndarray (4, 4)
        The camera's pose in the rig frame (OpenCV optical axes), metres.
    """

    name: str
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(0))
    distortion_model: str = ""
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    P: np.ndarray | None = None
    rig_from_camera: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.D = np.asarray(self.D, dtype=np.float64).ravel()
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.P = np.hstack([self.K, np.zeros((3, 1))]) if self.P is None else np.asarray(self.P, float).reshape(3, 4)
        self.rig_from_camera = np.asarray(self.rig_from_camera, dtype=np.float64).reshape(4, 4)

    @property
    def center(self) -> np.ndarray:
        """The optical centre in the rig frame (3,)."""
        return self.rig_from_camera[:3, 3].copy()

    def extrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R, t)`` taking rig points into the camera frame: ``x_cam = R @ x_rig + t``."""
        rot = self.rig_from_camera[:3, :3].T
        return rot, -rot @ self.rig_from_camera[:3, 3]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) of rig points (N, 3), with lens distortion, and whether
        each point is in front of the camera (N,).

        OpenCV's camera model (``cv2.projectPoints`` gives the same numbers, tested), in numpy:
        ``projectPoints`` takes about 1 s for the 2 million centres of a 128^3 grid, this 0.1 s.
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        rot, t = self.extrinsics()
        local = points @ rot.T + t
        depth = local[:, 2]
        in_front = depth > 1e-6
        z = np.where(in_front, depth, 1.0)
        x, y = local[:, 0] / z, local[:, 1] / z
        d = np.zeros(8)
        d[: min(8, self.D.size)] = self.D[:8]
        k1, k2, p1, p2, k3, k4, k5, k6 = d
        if d.any():
            r2 = x * x + y * y
            radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
            x, y = (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                    y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)
        K = self.K
        return np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=1), in_front

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """Normalized image coordinates (N, 2) of pixels (N, 2): the inverse of the lens model,
        iterated to 1e-10 (OpenCV's default 5 iterations leave pixels off at the corners of
        strong barrel lenses)."""
        import cv2

        pix = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        if not self.D.size or not self.D.any():
            return ((pix.reshape(-1, 2) - self.K[:2, 2]) @ np.linalg.inv(self.K[:2, :2]).T)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
        return cv2.undistortPoints(pix, self.K, self.D, R=None, P=None, criteria=criteria).reshape(-1, 2)

    def unproject(self, pixels: np.ndarray) -> np.ndarray:
        """Unit ray directions (N, 3) in the rig frame through pixels (N, 2)."""
        norm = self.undistort(pixels)
        d = np.concatenate([norm, np.ones((len(norm), 1))], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return d @ self.rig_from_camera[:3, :3].T

    def to_dict(self) -> dict:
        """Plain data (JSON-able)."""
        return {"name": self.name, "width": self.width, "height": self.height, "K": self.K.ravel().tolist(),
                "D": self.D.tolist(), "distortion_model": self.distortion_model, "R": self.R.ravel().tolist(),
                "P": self.P.ravel().tolist(), "rig_from_camera": self.rig_from_camera.ravel().tolist()}

    @classmethod
    def from_dict(cls, d: Mapping) -> Camera:
        return cls(str(d["name"]), int(d["width"]), int(d["height"]), d["K"], d.get("D", []),
                   d.get("distortion_model", ""), d.get("R", np.eye(3)), d.get("P"), d.get("rig_from_camera", np.eye(4)))


@dataclass
class _Image:
    log_time: int
    schema: str      # foxglove.CompressedImage or foxglove.RawImage
    encoding: str    # jpeg/png or rgb8/bgr8/mono8
    data: bytes
    width: int
    height: int
    where: str       # message number, topic and log time, for errors


@dataclass
class CaptureSession:
    """A validated capture session: cameras, synchronized frame sets, background images.

    Attributes
    ----------
    source : str
    cameras : dict[str, Camera]
        In name order.
    frame_times : ndarray (F,)
        Time of each complete frame set, seconds from the first.
    metadata : dict
        The ``pdbv.session`` metadata record.
    gaps : list of dict
        Incomplete frame sets left out: time (s) and the cameras missing.
    """

    source: str
    cameras: dict
    frame_times: np.ndarray
    metadata: dict
    gaps: list
    sync_tolerance: float
    _frames: list = field(repr=False, default_factory=list)       # per frame: {camera: _Image}
    _background: dict = field(repr=False, default_factory=dict)   # camera -> [_Image]

    @property
    def n_frames(self) -> int:
        return len(self._frames)

    @property
    def frame_rate(self) -> float:
        if "frame_rate" in self.metadata:
            return float(self.metadata["frame_rate"])
        return float(1.0 / np.median(np.diff(self.frame_times))) if self.n_frames > 1 else 0.0

    @property
    def capture_volume(self) -> np.ndarray | None:
        """``[[xmin, ymin, zmin], [xmax, ymax, zmax]]`` from the metadata, if given."""
        raw = self.metadata.get("capture_volume")
        return None if raw is None else np.asarray(json.loads(raw), dtype=np.float64).reshape(2, 3)

    def image(self, frame: int, camera: str) -> np.ndarray:
        """One image (H, W, 3) uint8 RGB."""
        return _decode(self._frames[frame][camera], self.source)

    def images(self, camera: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Images of frames ``start:stop`` of one camera (F, H, W, 3) uint8 RGB."""
        return np.stack([_decode(f[camera], self.source) for f in self._frames[start:stop]])

    def background(self, camera: str) -> np.ndarray:
        """The background images of one camera (B, H, W, 3) uint8 RGB."""
        return np.stack([_decode(im, self.source) for im in self._background[camera]])

    def check_images(self) -> int:
        """Decode every frame and background image once; :class:`SessionCorruptError` names
        the first that does not decode to its declared size. Returns the count decoded.

        :func:`read_session` checks image headers only (size, format); ``pdbv ingest`` calls
        this too, so a session whose pixels are broken is refused on ingest, not mid-run.
        """
        n = 0
        for frame in self._frames:
            for im in frame.values():
                _decode(im, self.source)
                n += 1
        for ims in self._background.values():
            for im in ims:
                _decode(im, self.source)
                n += 1
        return n

    def summary(self) -> dict:
        """Plain data for an artifact's metadata."""
        return {"cameras": list(self.cameras), "frames": self.n_frames, "frame_rate": round(self.frame_rate, 6),
                "background_frames": min((len(v) for v in self._background.values()), default=0),
                "gaps": len(self.gaps), "gap_times_s": [g["time_s"] for g in self.gaps[:20]],
                "sync_tolerance_s": self.sync_tolerance,
                "image_size": [next(iter(self.cameras.values())).width, next(iter(self.cameras.values())).height],
                **{k: v for k, v in self.metadata.items() if k in ("subject", "rig", "units", "up_axis")}}


# -- reading -------------------------------------------------------------------------------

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
    images: dict[str, list[_Image]] = {}
    backgrounds: dict[str, list[_Image]] = {}
    calibrations: dict[str, tuple[int, object]] = {}
    transforms: dict[str, object] = {}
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
                _take_message(record, channel, schemas.get(channel.schema_id), where, source, images, backgrounds,
                              calibrations, transforms)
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
    return _assemble(source, metadata, images, backgrounds, calibrations, transforms, sync_tolerance)


def _take_message(record, channel, schema, where, source, images, backgrounds, calibrations, transforms) -> None:
    from google.protobuf.message import DecodeError

    name = schema.name if schema is not None else ""
    if schema is None or schema.encoding != "protobuf" or name not in _SCHEMAS:
        if channel.topic.startswith("/cameras/") or channel.topic == TF_TOPIC:
            raise UnknownEncodingError(f"{where}: schema {name or '?'!r} ({getattr(schema, 'encoding', '?')}) is not "
                                       f"one of {', '.join(_SCHEMAS)} in protobuf", source=source)
        return  # other topics (audio, notes, ...) are not ours to judge
    msg = _message_class(name)()
    try:
        msg.ParseFromString(record.data)
    except DecodeError as exc:
        raise SessionCorruptError(f"{where}: {name} does not parse: {exc}", source=source) from None
    parts = channel.topic.strip("/").split("/")
    if name == "foxglove.FrameTransform":
        # Files need not be in log-time order (other recorders): the latest pose by log time
        # wins, as it would when played back in order.
        if msg.parent_frame_id == RIG_FRAME:
            known = transforms.get(msg.child_frame_id)
            if known is None or record.log_time >= known[0]:
                transforms[msg.child_frame_id] = (record.log_time, msg)
        return
    if len(parts) != 3 or parts[0] != "cameras":
        return
    camera, what = parts[1], parts[2]
    if name == "foxglove.CameraCalibration":
        if what != "calibration":
            raise SessionMismatchError(f"{where}: a calibration on an image topic", source=source)
        known = calibrations.get(camera)  # the earliest by log time, whatever the file order
        if known is None or record.log_time < known[0]:
            calibrations[camera] = (record.log_time, msg)
        return
    if what not in ("image", "background"):
        return
    if name == "foxglove.CompressedImage":
        fmt = msg.format.lower()
        if fmt not in COMPRESSED_FORMATS:
            raise UnknownEncodingError(f"{where}: image format {msg.format[:40]!r} (expected one of "
                                       f"{', '.join(COMPRESSED_FORMATS)})", source=source)
        width, height = _compressed_size(msg.data, fmt, where, source)
        if not (0 < width <= MAX_IMAGE_SIDE and 0 < height <= MAX_IMAGE_SIDE):
            raise SessionCorruptError(f"{where}: a {width}x{height} image (each side must be 1 to "
                                      f"{MAX_IMAGE_SIDE} pixels)", source=source)
        image = _Image(record.log_time, name, fmt, bytes(msg.data), width, height, where)
    else:
        if msg.encoding not in RAW_ENCODINGS:
            raise UnknownEncodingError(f"{where}: raw image encoding {msg.encoding[:40]!r} (expected one of "
                                       f"{', '.join(RAW_ENCODINGS)})", source=source)
        channels_n = RAW_ENCODINGS[msg.encoding]
        if not (0 < msg.width <= MAX_IMAGE_SIDE and 0 < msg.height <= MAX_IMAGE_SIDE):
            raise SessionCorruptError(f"{where}: a {msg.width}x{msg.height} image (each side must be 1 to "
                                      f"{MAX_IMAGE_SIDE} pixels)", source=source)
        if msg.step < msg.width * channels_n or len(msg.data) < msg.step * msg.height:
            raise SessionCorruptError(f"{where}: {len(msg.data)} bytes of data for a {msg.width}x{msg.height} "
                                      f"{msg.encoding} image with step {msg.step}", source=source)
        image = _Image(record.log_time, name, msg.encoding, bytes(msg.data[: msg.step * msg.height]), msg.width,
                       msg.height, where)
    (images if what == "image" else backgrounds).setdefault(camera, []).append(image)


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


def _png_chunks_intact(data: bytes) -> bool:
    """Every PNG chunk lies within the data with a matching CRC, and IEND closes them.

    Checked before OpenCV decodes: libpng through ``cv2.imdecode`` spent 3.5 s on an 84-byte
    PNG whose chunk bytes a fuzz case had mutated."""
    import zlib

    pos = 8
    while pos + 12 <= len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        end = pos + 12 + length
        if end > len(data):
            return False
        kind = data[pos + 4:pos + 8]
        if zlib.crc32(data[pos + 4:pos + 8 + length]) != struct.unpack(">I", data[end - 4:end])[0]:
            return False
        if kind == b"IEND":
            return True
        pos = end
    return False


def _decode(image: _Image, source: str) -> np.ndarray:
    import cv2

    if image.schema == "foxglove.CompressedImage":
        if image.encoding == "png" and not _png_chunks_intact(image.data):
            raise SessionCorruptError(f"{image.where}: the png data does not decode (a chunk is cut short or "
                                      "fails its CRC)", source=source)
        out = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
        if out is None or out.shape[:2] != (image.height, image.width):
            raise SessionCorruptError(f"{image.where}: the {image.encoding} data does not decode", source=source)
        return cv2.cvtColor(out, cv2.COLOR_BGR2RGB)
    n = RAW_ENCODINGS[image.encoding]
    rows = np.frombuffer(image.data, np.uint8).reshape(image.height, -1)  # step bytes per row
    arr = rows[:, : image.width * n].reshape(image.height, image.width, n)
    if image.encoding == "bgr8":
        return arr[:, :, ::-1].copy()
    if image.encoding == "mono8":
        return np.repeat(arr, 3, axis=2)
    return arr.copy()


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


def _assemble(source, metadata, images, backgrounds, calibrations, transforms, sync_tolerance) -> CaptureSession:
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


# -- writing -------------------------------------------------------------------------------

def write_session(cameras: Iterable[Camera], frames: Iterable[tuple[int, Mapping[str, np.ndarray]]],
                  background: Mapping[str, Iterable[np.ndarray]], metadata: Mapping[str, object],
                  image_format: str = "jpeg", jpeg_quality: int = 95) -> bytes:
    """A capture-session MCAP (see the module docstring) as bytes.

    Parameters
    ----------
    cameras : iterable of Camera
    frames : iterable of (log time ns, {camera: image (H, W, 3) uint8 RGB})
        Consumed one at a time, so a long session need not be in memory.
    background : {camera: iterable of images}
    metadata : mapping
        The ``pdbv.session`` record (values are stored as strings; lists as JSON).
    image_format : str
        ``jpeg``, ``png`` (foxglove.CompressedImage) or ``raw`` (foxglove.RawImage rgb8).
    """
    import cv2
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap.writer import CompressionType
    from mcap_protobuf.writer import Writer
    from scipy.spatial.transform import Rotation

    if image_format not in ("jpeg", "png", "raw"):
        raise SessionError(f"image_format must be jpeg, png or raw, got {image_format!r}")
    cameras = list(cameras)

    def stamp(ns: int) -> Timestamp:
        return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)

    def image_message(ns: int, cam: str, img: np.ndarray):
        img = np.ascontiguousarray(img, dtype=np.uint8)
        if image_format == "raw":
            return RawImage(timestamp=stamp(ns), frame_id=cam, width=img.shape[1], height=img.shape[0],
                            encoding="rgb8", step=img.shape[1] * 3, data=img.tobytes())
        # 4:4:4: chroma subsampling would smear colour edges, which background subtraction
        # then reads as foreground around the subject.
        params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality, cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                  cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444] if image_format == "jpeg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
        ok, enc = cv2.imencode("." + ("jpg" if image_format == "jpeg" else "png"), img[:, :, ::-1], params)
        if not ok:
            raise SessionError(f"OpenCV could not encode a {image_format} image for camera {cam}")
        return CompressedImage(timestamp=stamp(ns), frame_id=cam, data=enc.tobytes(), format=image_format)

    frames = iter(frames)
    first = next(frames, None)
    first_ns = int(first[0]) if first is not None else 0
    # JPEG and PNG payloads are already compressed: zstd over them saved 0.02% of a session
    # and cost its time on every read. Raw rgb8 frames are left to zstd.
    compression = CompressionType.ZSTD if image_format == "raw" else CompressionType.NONE
    out = io.BytesIO()
    with Writer(out, compression=compression) as writer:
        writer.add_metadata(METADATA_NAME, {k: v if isinstance(v, str) else json.dumps(v) for k, v in metadata.items()})
        for cam in cameras:
            q = Rotation.from_matrix(cam.rig_from_camera[:3, :3]).as_quat()
            t = cam.rig_from_camera[:3, 3]
            writer.write_message(TF_TOPIC, FrameTransform(
                timestamp=stamp(0), parent_frame_id=RIG_FRAME, child_frame_id=cam.name,
                translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))), log_time=0, publish_time=0)
            writer.write_message(calibration_topic(cam.name), CameraCalibration(
                timestamp=stamp(0), frame_id=cam.name, width=cam.width, height=cam.height,
                distortion_model=cam.distortion_model, D=cam.D.tolist(), K=cam.K.ravel().tolist(),
                R=cam.R.ravel().tolist(), P=cam.P.ravel().tolist()), log_time=0, publish_time=0)
        # The whole file in log-time order, as players that stream it expect: background
        # frame i of every camera at time min(i, first frame), then the frames.
        backgrounds = {cam.name: list(background.get(cam.name, [])) for cam in cameras}
        for i in range(max((len(v) for v in backgrounds.values()), default=0)):
            ns = min(i, first_ns)
            for cam in cameras:
                if i < len(backgrounds[cam.name]):
                    writer.write_message(background_topic(cam.name), image_message(ns, cam.name, backgrounds[cam.name][i]),
                                         log_time=ns, publish_time=ns)
        last = first_ns
        for ns, by_camera in _chain_first(first, frames):
            ns = int(ns)
            if ns < last:
                raise SessionError(f"frame times must not decrease: {ns} ns after {last} ns")
            last = ns
            for cam in cameras:
                if cam.name in by_camera:
                    writer.write_message(image_topic(cam.name), image_message(ns, cam.name, by_camera[cam.name]),
                                         log_time=ns, publish_time=ns)
    return out.getvalue()


def _chain_first(first, rest):
    if first is not None:
        yield first
        yield from rest


# -- OpenCV calibrations -------------------------------------------------------------------

def calibration_from_opencv(text: str | bytes, name: str, source: str = "<calibration>",
                            rig_from_camera: np.ndarray | None = None) -> Camera:
    """A :class:`Camera` from a calibration written by ``cv2.FileStorage`` (YAML or JSON).

    Reads ``camera_matrix`` (or ``K``), ``distortion_coefficients`` (or ``dist_coeffs``,
    ``D``), ``image_width`` / ``image_height`` (or ``width`` / ``height``), and optionally
    ``rectification_matrix`` / ``projection_matrix``; the pose from ``rvec`` + ``tvec`` (the
    rig-to-camera transform of ``cv2.calibrateCamera`` / ``solvePnP``) or ``R_rig`` + ``t_rig``
    (rig-to-camera rotation matrix and translation), unless ``rig_from_camera`` is given.
    """
    import cv2

    text = text.decode("utf-8", "replace") if isinstance(text, bytes) else text
    head = text.lstrip()
    if not head.startswith(("{", "%YAML")) and ":" in head:
        # YAML written by other tools lacks the header OpenCV's reader wants.
        text = "%YAML:1.0\n---\n" + text
    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except cv2.error as exc:
        raise SessionCorruptError(f"OpenCV cannot read the calibration: {str(exc).strip().splitlines()[-1]}",
                                  source=source) from None

    def node(*keys: str):
        for k in keys:
            n = fs.getNode(k)
            if not n.empty():
                return n
        return None

    def matrix(*keys: str, required: bool = False):
        n = node(*keys)
        if n is None:
            if required:
                raise MissingCalibrationError(f"no {' / '.join(keys)} in the calibration", source=source)
            return None
        m = n.mat()
        if m is None:
            values = [n.at(i).real() for i in range(n.size())] if n.isSeq() else None
            if values is None:
                raise SessionCorruptError(f"{keys[0]} is not a matrix", source=source)
            m = np.asarray(values)
        return np.asarray(m, dtype=np.float64)

    def integer(*keys: str) -> int:
        n = node(*keys)
        if n is None:
            raise MissingCalibrationError(f"no {' / '.join(keys)} in the calibration", source=source)
        return int(n.real())

    K = matrix("camera_matrix", "K", "cameraMatrix", required=True)
    if K.size != 9:
        raise SessionCorruptError(f"camera_matrix has {K.size} values, expected 9", source=source)
    D = matrix("distortion_coefficients", "dist_coeffs", "distCoeffs", "D")
    D = np.zeros(0) if D is None else D.ravel()
    model = {0: "", 4: "plumb_bob", 5: "plumb_bob", 8: "rational_polynomial"}.get(D.size)
    if model is None:
        raise UnknownEncodingError(f"{D.size} distortion coefficients (expected 0, 4, 5 or 8)", source=source)
    if D.size == 4:
        D = np.append(D, 0.0)
    width, height = integer("image_width", "width"), integer("image_height", "height")
    R = matrix("rectification_matrix", "R")
    P = matrix("projection_matrix", "P")
    pose = rig_from_camera
    if pose is None:
        rvec, tvec = matrix("rvec"), matrix("tvec")
        rot_rig, t_rig = matrix("R_rig"), matrix("t_rig")
        pose = np.eye(4)
        if rvec is not None and tvec is not None:
            rot_rig, t_rig = cv2.Rodrigues(rvec.reshape(3, 1))[0], tvec.reshape(3)
        if rot_rig is not None and t_rig is not None:  # camera <- rig; the pose is its inverse
            pose[:3, :3] = rot_rig.reshape(3, 3).T
            pose[:3, 3] = -rot_rig.reshape(3, 3).T @ t_rig.reshape(3)
    fs.release()
    return Camera(name, width, height, K, D, model, np.eye(3) if R is None else R,
                  None if P is None else P, pose)
