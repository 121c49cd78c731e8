"""Synthetic capture sessions with ground truth: a capsule body rendered into calibrated cameras.

The rig frame is the motion's world frame (Y up, metres). ``n_cameras`` pinhole cameras
stand around the subject on a circle of radius ``distance``, every one on its own line of
sight: evenly spaced cameras face each other in pairs along shared lines, and a camera across
the subject sees nearly the silhouette of the one facing it, so camera ``i`` looks along
azimuth ``i * 180 / n`` and every other one from the far side (8 cameras at 0, 45, 90, 135,
202.5, 247.5, 292.5 and 337.5 degrees). They stand at ``camera_height`` (every other one at
``high_camera_height``), looking at the middle of the subject's path, with mild lens distortion
(plumb_bob). With perfect silhouettes the 8-camera visual hull of three real takes (a Bandai
Namco gesture and kick, a CMU walk) covers the body at IoU 0.890 / 0.910 / 0.877 with this rig,
against 0.879 / 0.912 / 0.854 for evenly spaced cameras at 4.0 and 1.6 m; no rig of 38 measured
(distances 2.5-4 m, heights 1.5-4 m, even or distinct lines) passes 0.878 on the walk
(benchmarks/visual_hull_rigs.py). Each image is the
capsule body ray-cast with open3d's ``RaycastingScene`` (a colour per body part, Lambert
shading toward the camera) over a per-camera textured background, plus Gaussian sensor noise.
Background frames are the same cameras with no subject, each with its own noise.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from pdbv.ingest import Camera, Motion, write_session

from .body import CapsuleBody, capsule_body


@dataclass
class SyntheticRig:
    """How to film a synthetic session.

    Attributes
    ----------
    n_cameras : int
    width, height : int
        Image size, pixels.
    fov : float
        Horizontal field of view, degrees.
    distance, camera_height, high_camera_height : float
        Metres from the subject's centre, and above the floor (odd and even cameras).
    cover_path : bool
        Where the subject's path leaves some camera's view at ``distance`` (a walk across
        the room), stand the rig back, in 0.5 m steps, to the nearest distance that keeps
        every frame in every view; False: keep ``distance`` and warn.
    distinct_lines : bool
        Every camera on its own line of sight (see the module docstring); False: evenly
        spaced azimuths.
    distortion : tuple of float
        plumb_bob k1, k2, p1, p2, k3 of every camera.
    background_frames : int
    noise_sigma : float
        Gaussian sensor noise, grey levels.
    image_format : str
        ``jpeg``, ``png`` or ``raw``.
    seed : int
    """

    n_cameras: int = 8
    width: int = 640
    height: int = 480
    fov: float = 60.0
    distance: float = 3.0
    cover_path: bool = True
    camera_height: float = 2.5
    high_camera_height: float = 2.5
    distinct_lines: bool = True
    distortion: tuple = (-0.08, 0.01, 0.0, 0.0, 0.0)
    background_frames: int = 8
    noise_sigma: float = 2.0
    image_format: str = "jpeg"
    seed: int = 0


def rig_cameras(rig: SyntheticRig, centre: np.ndarray, look_height: float = 0.9) -> list[Camera]:
    """The rig's cameras around ``centre`` (3,) in a Y-up frame."""
    fx = 0.5 * rig.width / np.tan(np.radians(rig.fov) / 2)
    K = np.array([[fx, 0, (rig.width - 1) / 2], [0, fx, (rig.height - 1) / 2], [0, 0, 1]])
    up = np.array([0.0, 1.0, 0.0])
    target = np.array([centre[0], look_height, centre[2]])
    cams = []
    for i in range(rig.n_cameras):
        a = np.pi * i / rig.n_cameras + (np.pi if i % 2 else 0.0) if rig.distinct_lines else 2 * np.pi * i / rig.n_cameras
        h = rig.high_camera_height if i % 2 == 0 else rig.camera_height
        c = np.array([centre[0] + rig.distance * np.cos(a), h, centre[2] + rig.distance * np.sin(a)])
        z = target - c
        z /= np.linalg.norm(z)
        y = -up - (-up @ z) * z
        y /= np.linalg.norm(y)
        x = np.cross(y, z)
        pose = np.eye(4)
        pose[:3, :3] = np.stack([x, y, z], axis=1)
        pose[:3, 3] = c
        model = "plumb_bob" if any(rig.distortion) else ""
        cams.append(Camera(f"cam{i}", rig.width, rig.height, K, list(rig.distortion) if model else [], model,
                           rig_from_camera=pose))
    return cams


def camera_rays(camera: Camera) -> np.ndarray:
    """Unit ray directions of every pixel in the rig frame (H * W, 3), through the lens distortion."""
    v, u = np.divmod(np.arange(camera.width * camera.height, dtype=np.float64), camera.width)
    return camera.unproject(np.stack([u, v], axis=1))


def background_texture(camera_index: int, width: int, height: int, seed: int, tint: float = 0.15) -> np.ndarray:
    """A textured backdrop (H, W, 3) uint8: grey blotches at a few scales with a faint colour
    ``tint``, like a studio's cloth and floor; the subject wears a coloured suit."""
    import cv2

    rng = np.random.default_rng([seed, camera_index])
    img = np.zeros((height, width, 3))
    for scale, weight in ((64, 0.6), (16, 0.3), (4, 0.1)):
        small = rng.uniform(0, 1, (max(2, height // scale), max(2, width // scale), 3))
        small = (1 - tint) * small.mean(axis=2, keepdims=True) + tint * small
        img += weight * cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    img = 40 + 170 * (img - img.min()) / max(np.ptp(img), 1e-9)
    return np.clip(img, 0, 255).astype(np.uint8)


def _palette(n: int) -> np.ndarray:
    import colorsys

    return np.array([colorsys.hsv_to_rgb((0.61 * i) % 1.0, 0.55, 0.95) for i in range(n)]) * 255


def _unit_capsule_parts(resolution: int = 16):
    """A unit sphere and a unit cylinder (z from -0.5 to 0.5) as vertex and triangle arrays."""
    import open3d as o3d

    sphere = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=resolution)
    cyl = o3d.geometry.TriangleMesh.create_cylinder(radius=1.0, height=1.0, resolution=2 * resolution, split=1)
    return (np.asarray(sphere.vertices), np.asarray(sphere.triangles)), (np.asarray(cyl.vertices), np.asarray(cyl.triangles))


def _frame_to(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A rotation taking +z to the direction a -> b (3, 3)."""
    z = b - a
    n = np.linalg.norm(z)
    z = z / n if n > 1e-12 else np.array([0.0, 0.0, 1.0])
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


class BodyRenderer:
    """Ray-casts a capsule body into cameras with open3d's RaycastingScene."""

    def __init__(self, body: CapsuleBody, cameras: list[Camera], rig: SyntheticRig):
        self.body, self.cameras, self.rig = body, cameras, rig
        self.rays = [camera_rays(c).astype(np.float32) for c in cameras]
        self.textures = [background_texture(i, c.width, c.height, rig.seed) for i, c in enumerate(cameras)]
        self.colors = _palette(len(body.names))
        self.sphere, self.cylinder = _unit_capsule_parts()

    def _scene(self, frame: int):
        import open3d as o3d

        scene = o3d.t.geometry.RaycastingScene()
        (sv, st), (cv, ct) = self.sphere, self.cylinder
        # The cylinder's rim at z = -0.5 takes the start radius, at z = +0.5 the end radius.
        taper = cv[:, 2] > 0
        for a, b, r0, r1 in zip(self.body.starts[frame], self.body.ends[frame], self.body.radii, self.body.end_radii,
                                strict=True):
            rot = _frame_to(a, b)
            length = float(np.linalg.norm(b - a))
            scale = np.where(taper, r1, r0)[:, None] * [1.0, 1.0, 0.0] + [0.0, 0.0, length]
            verts = np.concatenate([sv * r0 + a, sv * r1 + b, ((cv * scale) @ rot.T) + (a + b) / 2])
            tris = np.concatenate([st, st + len(sv), ct + 2 * len(sv)])
            scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)), o3d.core.Tensor(tris.astype(np.uint32)))
        return scene

    def _hits(self, frame: int) -> Iterator[tuple[Camera, np.ndarray, np.ndarray, np.ndarray]]:
        """Per camera: its ray directions, the capsule each pixel's ray hits (-1: none) and
        the surface normal there, pixels in row-major order."""
        import open3d as o3d

        scene = self._scene(frame)
        for cam, rays in zip(self.cameras, self.rays, strict=True):
            origin = np.broadcast_to(cam.center.astype(np.float32), rays.shape)
            hits = scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(np.concatenate([origin, rays], axis=1))))
            geom = hits["geometry_ids"].numpy().astype(np.int64)
            geom[geom == scene.INVALID_ID] = -1
            yield cam, rays, geom, hits["primitive_normals"].numpy()

    def render(self, frame: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Every camera's image of ``frame`` (H, W, 3) uint8 RGB."""
        out = {}
        for (cam, rays, geom, normals), tex in zip(self._hits(frame), self.textures, strict=True):
            hit = geom >= 0
            shade = 0.35 + 0.65 * np.abs(np.sum(normals * rays, axis=1))
            img = tex.reshape(-1, 3).astype(np.float64)
            img[hit] = self.colors[geom[hit]] * shade[hit, None]
            out[cam.name] = self._noisy(img.reshape(cam.height, cam.width, 3), rng)
        return out

    def masks(self, frame: int) -> dict[str, np.ndarray]:
        """Every camera's exact silhouette of ``frame`` (H, W) bool: the pixels whose ray hits
        the body (no noise, no background subtraction)."""
        return {cam.name: (geom >= 0).reshape(cam.height, cam.width) for cam, _, geom, _ in self._hits(frame)}

    def background(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        return {c.name: self._noisy(t.astype(np.float64), rng) for c, t in zip(self.cameras, self.textures, strict=True)}

    def _noisy(self, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return np.clip(img + rng.normal(0.0, self.rig.noise_sigma, img.shape), 0, 255).astype(np.uint8)


@dataclass
class SyntheticSession:
    """A rendered session and its ground truth."""

    mcap: bytes
    cameras: list
    body: CapsuleBody
    joint_positions: dict        # canonical (or own) joint name -> (F, 3)
    capture_volume: np.ndarray   # (2, 3)
    frame_rate: float
    frames_outside: list = None  # frames where some of the body leaves some camera's image
    covering_distance: float | None = None  # a rig distance that keeps the whole path in view
    distance: float | None = None  # the rig's distance as filmed (``cover_path`` may have stood it back)

    @property
    def warnings(self) -> list[str]:
        """What a person filming this would want to know: the subject left the views."""
        if not self.frames_outside:
            return []
        n = self.body.starts.shape[0]
        span = float(np.linalg.norm(np.ptp(self.capture_volume[:, [0, 2]], axis=0)))
        advice = (f"a rig at --distance {self.covering_distance:g} m keeps it in every view"
                  if self.covering_distance else "no rig distance up to 30 m keeps it in every view: film fewer frames")
        return [f"the subject leaves the view of at least one camera in {len(self.frames_outside)} of {n} frames "
                f"(its path spans {span:.1f} m across the floor); those frames carve poorly or not at all: {advice}"]


def frames_outside_view(body: CapsuleBody, cameras: list[Camera]) -> list[int]:
    """Frames in which a capsule end (padded by its radius) projects outside some camera's
    image or behind it."""
    r = max(body.radii.max(), body.end_radii.max())
    pts = np.concatenate([body.starts, body.ends], axis=1)  # (F, 2C, 3)
    corners = np.array([[dx, dy, dz] for dx in (-r, r) for dy in (-r, r) for dz in (-r, r)])
    outside = np.zeros(pts.shape[0], dtype=bool)
    for cam in cameras:
        padded = (pts[:, :, None, :] + corners).reshape(-1, 3)
        pix, in_front = cam.project(padded)
        inside = in_front & (pix[:, 0] >= 0) & (pix[:, 0] <= cam.width - 1) & (pix[:, 1] >= 0) \
            & (pix[:, 1] <= cam.height - 1)
        outside |= ~inside.reshape(pts.shape[0], -1).all(axis=1)
    return [int(k) for k in np.flatnonzero(outside)]


def covering_distance(rig: SyntheticRig, body: CapsuleBody, centre: np.ndarray, look_height: float,
                      longest: float = 30.0) -> float | None:
    """The nearest rig distance (in 0.5 m steps from ``rig.distance``) at which no frame
    leaves any camera's view; None if none up to ``longest`` metres does."""
    import dataclasses

    for d in np.arange(rig.distance, longest + 1e-9, 0.5):
        cams = rig_cameras(dataclasses.replace(rig, distance=float(d)), centre, look_height=look_height)
        if not frames_outside_view(body, cams):
            return float(d)
    return None


def capture_volume_of(body: CapsuleBody, margin: float = 0.15) -> np.ndarray:
    """A box (2, 3) around every capsule over the take, standing on its lowest point."""
    r = max(body.radii.max(), body.end_radii.max())
    pts = np.concatenate([body.starts, body.ends], axis=1).reshape(-1, 3)
    lo, hi = pts.min(axis=0) - r - margin, pts.max(axis=0) + r + margin
    return np.stack([lo, hi])


def render_session(motion: Motion, rig: SyntheticRig | None = None, subject: str = "synthetic",
                   progress: Callable[[int, int], None] | None = None) -> SyntheticSession:
    """Film ``motion`` with a synthetic rig: the session MCAP plus its ground truth.

    ``progress(done, total)`` is called after each frame.
    """
    from pdbv.ingest import canonical_joint_positions

    rig = rig or SyntheticRig()
    body = capsule_body(motion)
    volume = capture_volume_of(body)
    centre = volume.mean(axis=0)
    look_height = float(np.clip(centre[1], 0.5, 1.2))
    cameras = rig_cameras(rig, centre, look_height=look_height)
    outside = frames_outside_view(body, cameras)
    covering = covering_distance(rig, body, centre, look_height) if outside else None
    if covering is not None and rig.cover_path:
        import dataclasses

        rig = dataclasses.replace(rig, distance=covering)
        cameras = rig_cameras(rig, centre, look_height=look_height)
        outside = []
    renderer = BodyRenderer(body, cameras, rig)
    rng = np.random.default_rng(rig.seed)
    background = {c.name: [] for c in cameras}
    for _ in range(rig.background_frames):
        for name, img in renderer.background(rng).items():
            background[name].append(img)
    period_ns = 1e9 / motion.frame_rate

    def frames() -> Iterator[tuple[int, dict]]:
        for k in range(motion.n_frames):
            yield int(round(1e9 + k * period_ns)), renderer.render(k, rng)
            if progress is not None:
                progress(k + 1, motion.n_frames)

    metadata = {"subject": subject, "rig": f"synthetic-{rig.n_cameras}", "frame_rate": f"{motion.frame_rate:.9g}",
                "units": "m", "up_axis": "y", "capture_volume": json.dumps(volume.round(4).tolist()),
                "source_motion": str(motion.metadata.get("source", motion.metadata.get("file_name", "")))}
    data = write_session(cameras, frames(), background, metadata, image_format=rig.image_format)
    return SyntheticSession(data, cameras, body, canonical_joint_positions(motion), volume, motion.frame_rate,
                            outside, covering, rig.distance)
