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

:func:`~.session_reader.read_session` checks CRCs, that every camera has a calibration and that its images
have the calibrated size, that time stamps increase per camera and that the frame sets are
complete within a sync tolerance (incomplete sets are reported as gaps and left out).
Every problem is a typed :class:`~ingest.errors.SessionError` naming the file and the place
(message number, topic, log time or byte offset).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field

import numpy as np

from .errors import (
    SessionCorruptError,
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
SCHEMAS = ("foxglove.CompressedImage", "foxglove.RawImage", "foxglove.CameraCalibration", "foxglove.FrameTransform")


def image_topic(camera: str) -> str:
    return f"/cameras/{camera}/image"


def background_topic(camera: str) -> str:
    return f"/cameras/{camera}/background"


def calibration_topic(camera: str) -> str:
    return f"/cameras/{camera}/calibration"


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

    def encoded_image(self, frame: int, camera: str) -> tuple[bytes, str] | None:
        """One image's stored bytes and media type (``image/jpeg``, ``image/png``) where it
        is stored compressed; None for a raw image (:meth:`image` decodes either)."""
        image = self._frames[frame][camera]
        if image.schema != "foxglove.CompressedImage":
            return None
        return image.data, f"image/{image.encoding}"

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


