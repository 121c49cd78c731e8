"""The calibrated pinhole camera of capture sessions, and calibrations written by OpenCV."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .errors import (
    MissingCalibrationError,
    SessionCorruptError,
    UnknownEncodingError,
)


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

    storage = _OpenCVStorage(text, source)
    K = storage.matrix("camera_matrix", "K", "cameraMatrix", required=True)
    if K.size != 9:
        raise SessionCorruptError(f"camera_matrix has {K.size} values, expected 9", source=source)
    D = storage.matrix("distortion_coefficients", "dist_coeffs", "distCoeffs", "D")
    D = np.zeros(0) if D is None else D.ravel()
    model = {0: "", 4: "plumb_bob", 5: "plumb_bob", 8: "rational_polynomial"}.get(D.size)
    if model is None:
        raise UnknownEncodingError(f"{D.size} distortion coefficients (expected 0, 4, 5 or 8)", source=source)
    if D.size == 4:
        D = np.append(D, 0.0)
    width, height = storage.integer("image_width", "width"), storage.integer("image_height", "height")
    R = storage.matrix("rectification_matrix", "R")
    P = storage.matrix("projection_matrix", "P")
    pose = rig_from_camera
    if pose is None:
        pose = np.eye(4)
        rvec, tvec = storage.matrix("rvec"), storage.matrix("tvec")
        rot_rig, t_rig = storage.matrix("R_rig"), storage.matrix("t_rig")
        if rvec is not None and tvec is not None:
            rot_rig, t_rig = cv2.Rodrigues(rvec.reshape(3, 1))[0], tvec.reshape(3)
        if rot_rig is not None and t_rig is not None:  # camera <- rig; the pose is its inverse
            pose[:3, :3] = rot_rig.reshape(3, 3).T
            pose[:3, 3] = -rot_rig.reshape(3, 3).T @ t_rig.reshape(3)
    storage.release()
    return Camera(name, width, height, K, D, model, np.eye(3) if R is None else R,
                  None if P is None else P, pose)


class _OpenCVStorage:
    """A ``cv2.FileStorage`` in memory, read by any of several key spellings."""

    def __init__(self, text: str | bytes, source: str):
        import cv2

        self.source = source
        text = text.decode("utf-8", "replace") if isinstance(text, bytes) else text
        head = text.lstrip()
        if not head.startswith(("{", "%YAML")) and ":" in head:
            # YAML written by other tools lacks the header OpenCV's reader wants.
            text = "%YAML:1.0\n---\n" + text
        try:
            self.fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
        except cv2.error as exc:
            raise SessionCorruptError(f"OpenCV cannot read the calibration: {str(exc).strip().splitlines()[-1]}",
                                      source=source) from None

    def node(self, *keys: str):
        for k in keys:
            n = self.fs.getNode(k)
            if not n.empty():
                return n
        return None

    def matrix(self, *keys: str, required: bool = False) -> np.ndarray | None:
        n = self.node(*keys)
        if n is None:
            if required:
                raise MissingCalibrationError(f"no {' / '.join(keys)} in the calibration", source=self.source)
            return None
        m = n.mat()
        if m is None:
            if not n.isSeq():
                raise SessionCorruptError(f"{keys[0]} is not a matrix", source=self.source)
            m = np.asarray([n.at(i).real() for i in range(n.size())])
        return np.asarray(m, dtype=np.float64)

    def integer(self, *keys: str) -> int:
        n = self.node(*keys)
        if n is None:
            raise MissingCalibrationError(f"no {' / '.join(keys)} in the calibration", source=self.source)
        return int(n.real())

    def release(self) -> None:
        self.fs.release()
