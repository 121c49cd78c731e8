"""Voxel carving (the seed's App. A.1.1): a voxel is occupied when at least ``min_cameras``
cameras see its centre inside their silhouette.

A :class:`VoxelGrid` (bounds and voxel size) and the calibrated cameras give a
:class:`LookupTable`: for every voxel centre, the pixel it projects to in every camera
(through the lens distortion, with OpenCV), or "not seen" when it falls outside the image or
behind the camera. It depends only on (grid, calibration), whose digest names it, so it is
built once per rig and reused. Carving a frame then costs a gather per camera; the fast path
tests only the voxels still alive, camera by camera, and drops a voxel as soon as it has
missed more than ``N - min_cameras`` cameras.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pdbv.ingest import Camera

from .errors import CaptureError

NOT_SEEN = -1


@dataclass(frozen=True)
class VoxelGrid:
    """An axis-aligned grid of cubic voxels.

    Attributes
    ----------
    origin : tuple of float
        The minimum corner (x, y, z), metres.
    voxel_size : float
        Edge length, metres.
    shape : tuple of int
        Voxels along x, y, z.
    """

    origin: tuple
    voxel_size: float
    shape: tuple

    @classmethod
    def from_bounds(cls, bounds: np.ndarray, resolution: int = 128, voxel_size: float | None = None) -> VoxelGrid:
        """A grid over ``bounds`` (2, 3): ``resolution`` voxels along the longest side, or the
        given ``voxel_size``."""
        bounds = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
        extent = bounds[1] - bounds[0]
        if np.any(extent <= 0):
            raise CaptureError(f"bounds {bounds.tolist()} are empty")
        size = float(voxel_size) if voxel_size else float(extent.max() / resolution)
        shape = tuple(int(n) for n in np.maximum(np.ceil(extent / size - 1e-9), 1))
        return cls(tuple(float(x) for x in bounds[0]), size, shape)

    @property
    def n_voxels(self) -> int:
        return int(np.prod(self.shape))

    def centers(self) -> np.ndarray:
        """Voxel centres (N, 3) in C order over (x, y, z)."""
        axes = [self.origin[i] + (np.arange(n) + 0.5) * self.voxel_size for i, n in enumerate(self.shape)]
        gx, gy, gz = np.meshgrid(*axes, indexing="ij")
        return np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)

    def to_dict(self) -> dict:
        return {"origin": list(self.origin), "voxel_size": self.voxel_size, "shape": list(self.shape)}

    @classmethod
    def from_dict(cls, d: Mapping) -> VoxelGrid:
        return cls(tuple(float(x) for x in d["origin"]), float(d["voxel_size"]), tuple(int(n) for n in d["shape"]))


def lookup_digest(grid: VoxelGrid, cameras: Sequence[Camera]) -> str:
    """The sha256 of (grid, calibration): the name of their lookup table."""
    payload = {"grid": grid.to_dict(), "cameras": [c.to_dict() for c in cameras]}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


@dataclass
class LookupTable:
    """Voxel centre -> pixel index in every camera.

    Attributes
    ----------
    grid : VoxelGrid
    cameras : list of str
    pixels : ndarray (C, N) int32
        Flat pixel index ``row * width + col`` of each voxel centre in each camera, or
        ``NOT_SEEN``.
    sizes : ndarray (C, 2) int
        Width and height of each camera.
    digest : str
        :func:`lookup_digest` of the grid and calibration it was built from.
    """

    grid: VoxelGrid
    cameras: list
    pixels: np.ndarray
    sizes: np.ndarray
    digest: str

    def to_arrays(self) -> dict:
        return {"pixels": self.pixels, "sizes": self.sizes, "cameras": np.array(self.cameras),
                "grid": np.array(json.dumps(self.grid.to_dict())), "digest": np.array(self.digest)}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> LookupTable:
        return cls(VoxelGrid.from_dict(json.loads(str(arrays["grid"]))), [str(c) for c in arrays["cameras"]],
                   np.asarray(arrays["pixels"], dtype=np.int32), np.asarray(arrays["sizes"]), str(arrays["digest"]))


def build_lookup_table(grid: VoxelGrid, cameras: Sequence[Camera]) -> LookupTable:
    """Project every voxel centre into every camera (see the module docstring)."""
    centers = grid.centers()
    pixels = np.empty((len(cameras), len(centers)), dtype=np.int32)
    for i, cam in enumerate(cameras):
        uv, in_front = cam.project(centers)
        col, row = np.floor(uv[:, 0] + 0.5), np.floor(uv[:, 1] + 0.5)
        seen = in_front & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
        # Far outside the image the distortion polynomial folds back in: a point counts only
        # when its undistorted direction is within the image corners' (plus a margin).
        rot, t = cam.extrinsics()
        local = centers @ rot.T + t
        with np.errstate(divide="ignore", invalid="ignore"):
            r2 = (local[:, 0] ** 2 + local[:, 1] ** 2) / local[:, 2] ** 2
        seen &= r2 <= 1.21 * _corner_radius2(cam)
        pixels[i] = np.where(seen, row * cam.width + col, NOT_SEEN).astype(np.int32)
    sizes = np.array([[c.width, c.height] for c in cameras])
    return LookupTable(grid, [c.name for c in cameras], pixels, sizes, lookup_digest(grid, cameras))


def _corner_radius2(cam: Camera) -> float:
    """The largest squared normalized radius of the image corners, undistorted."""
    corners = np.array([[0, 0], [cam.width - 1, 0], [0, cam.height - 1], [cam.width - 1, cam.height - 1]], float)
    return float(np.max(np.sum(cam.undistort(corners) ** 2, axis=1)))


def carve(masks: Mapping[str, np.ndarray] | Sequence[np.ndarray], table: LookupTable,
          min_cameras: int | None = None) -> np.ndarray:
    """Occupancy of one frame (X, Y, Z) bool from its silhouettes.

    Parameters
    ----------
    masks : {camera: (H, W) bool} or a sequence in ``table.cameras`` order
    table : LookupTable
    min_cameras : int, optional
        T, the cameras that must see a voxel inside their silhouette; default every camera
        (T = N, the visual hull: it measured best on the default 8-camera rig, see
        benchmarks/README.md; T = N - 1 forgives a hole in one silhouette).
    """
    n = len(table.cameras)
    if isinstance(masks, Mapping):
        missing = [c for c in table.cameras if c not in masks]
        if missing:
            raise CaptureError(f"no silhouette for camera(s) {missing}")
        masks = [masks[c] for c in table.cameras]
    if len(masks) != n:
        raise CaptureError(f"{len(masks)} silhouettes for {n} cameras")
    t = n if min_cameras is None else int(min_cameras)
    if not 1 <= t <= n:
        raise CaptureError(f"min_cameras must be within 1..{n}, got {t}")
    allowed = n - t
    # A False sentinel after the last pixel: NOT_SEEN (-1) indexes it.
    flat = []
    for m, (w, h) in zip(masks, table.sizes, strict=True):
        m = np.asarray(m, dtype=bool)
        if m.shape != (h, w):
            raise CaptureError(f"a silhouette is {m.shape[1]}x{m.shape[0]}, its camera {w}x{h}")
        flat.append(np.append(m.ravel(), False))
    alive = None
    misses = None
    for i in range(n):
        idx = table.pixels[i] if alive is None else table.pixels[i, alive]
        inside = flat[i][idx]
        if alive is None:
            if allowed == 0:
                alive = np.flatnonzero(inside)
                misses = np.zeros(len(alive), dtype=np.int8)
                continue
            alive = np.arange(table.grid.n_voxels)
            misses = (~inside).astype(np.int8)
        else:
            misses = misses + (~inside)
        keep = misses <= allowed
        alive, misses = alive[keep], misses[keep]
    occupancy = np.zeros(table.grid.n_voxels, dtype=bool)
    occupancy[alive] = True
    return occupancy.reshape(table.grid.shape)


@dataclass
class VolumeSequence:
    """Carved occupancy over frames.

    Attributes
    ----------
    grid : VoxelGrid
    occupancy : ndarray (F, X, Y, Z) bool
    frames : ndarray (F,) int
        Frame numbers in the session.
    times : ndarray (F,)
        Seconds.
    min_cameras : int
    """

    grid: VoxelGrid
    occupancy: np.ndarray
    frames: np.ndarray
    times: np.ndarray
    min_cameras: int

    def to_arrays(self) -> dict:
        """Plain arrays (bit-packed occupancy) for ``np.savez_compressed``; no pickles."""
        flat = self.occupancy.reshape(len(self.occupancy), -1)
        return {"occupancy": np.packbits(flat, axis=1), "grid": np.array(json.dumps(self.grid.to_dict())),
                "frames": np.asarray(self.frames, dtype=np.int64), "times": np.asarray(self.times, dtype=np.float64),
                "min_cameras": np.array(self.min_cameras)}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> VolumeSequence:
        grid = VoxelGrid.from_dict(json.loads(str(arrays["grid"])))
        packed = np.asarray(arrays["occupancy"])
        occ = np.unpackbits(packed, axis=1, count=grid.n_voxels).astype(bool).reshape(len(packed), *grid.shape)
        return cls(grid, occ, np.asarray(arrays["frames"]), np.asarray(arrays["times"]), int(arrays["min_cameras"]))

    @classmethod
    def concatenate(cls, parts: Sequence[VolumeSequence]) -> VolumeSequence:
        """Batches of one session in frame order as one sequence."""
        if not parts:
            raise CaptureError("no volume batches to concatenate")
        grids = {p.grid for p in parts}
        if len(grids) != 1:
            raise CaptureError("volume batches were carved on different grids")
        return cls(parts[0].grid, np.concatenate([p.occupancy for p in parts]),
                   np.concatenate([p.frames for p in parts]), np.concatenate([p.times for p in parts]),
                   parts[0].min_cameras)


def occupancy_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two occupancy grids (1.0 when both are empty)."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b) / union)


def occupied_points(occupancy: np.ndarray, grid: VoxelGrid) -> np.ndarray:
    """Centres (N, 3) of the occupied voxels, metres."""
    idx = np.argwhere(occupancy)
    return np.asarray(grid.origin) + (idx + 0.5) * grid.voxel_size


def point_cloud_ply(points: np.ndarray) -> bytes:
    """A binary PLY point cloud written by open3d (readable by open3d, MeshLab, CloudCompare)."""
    import os
    import tempfile

    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    fd, path = tempfile.mkstemp(suffix=".ply")
    os.close(fd)
    try:
        if not o3d.io.write_point_cloud(path, cloud, write_ascii=False):
            raise OSError("open3d could not write the PLY point cloud")
        with open(path, "rb") as f:
            return f.read()
    finally:
        os.unlink(path)


def capture_bounds(cameras: Sequence[Camera], capture_volume, extent: float) -> np.ndarray:
    """The box (2, 3) to carve: the session's ``capture_volume`` when it has one, else a cube
    of side ``extent`` metres around the point nearest every camera's optical axis (the
    least-squares solution of sum (I - d d^T)(p - c) = 0)."""
    if capture_volume is not None and len(capture_volume):
        return np.asarray(capture_volume, dtype=np.float64)
    a, b = np.zeros((3, 3)), np.zeros(3)
    for cam in cameras:
        d = cam.rig_from_camera[:3, 2]
        proj = np.eye(3) - np.outer(d, d)
        a += proj
        b += proj @ cam.center
    centre = np.linalg.lstsq(a, b, rcond=None)[0]
    return np.stack([centre - extent / 2, centre + extent / 2])
