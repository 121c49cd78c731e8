"""Writing capture-session MCAP files (the format is in :mod:`.session`)."""

from __future__ import annotations

import io
import json
from collections.abc import Iterable, Mapping

import numpy as np

from .camera import Camera
from .errors import SessionError
from .session import (
    METADATA_NAME,
    RIG_FRAME,
    TF_TOPIC,
    background_topic,
    calibration_topic,
    image_topic,
)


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


