"""The canonical motion model: a :class:`Skeleton` and a :class:`Motion` on it.

Conventions
-----------
- Lengths are metres.
- Quaternions are scipy's scalar-last ``(x, y, z, w)``, unit norm, and hemisphere-continuous
  over time (``q[t] . q[t-1] >= 0``), with ``w >= 0`` in the first frame.
- A joint's local transform is ``T(translation) R(rotation)``; its translation is its
  ``offset`` unless the source file has position channels for it, in which case the
  per-frame values replace the offset (BVH semantics as Bandai Namco and CMU files use them).
- Joints are ordered parents-before-children (the BVH order), so forward kinematics is one
  pass over joints, vectorized over frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from . import quaternion
from .errors import MotionError

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")


@dataclass(frozen=True)
class EndSite:
    """A BVH ``End Site``: a fixed point (offset in metres) on a joint, such as a fingertip."""

    parent: int
    offset: np.ndarray


@dataclass(frozen=True)
class Skeleton:
    """Joint names, parents, rest offsets and the channels each joint had in its source.

    Attributes
    ----------
    names : tuple of str, length J
    parents : ndarray of int, shape (J,)
        Parent index, -1 for a root; ``parents[j] < j``.
    offsets : ndarray, shape (J, 3)
        Rest translation of each joint relative to its parent, metres.
    channels : tuple of tuple of str, length J
        The BVH channel names of each joint, in file order (``()`` for a fixed joint).
    end_sites : tuple of EndSite
    """

    names: tuple
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple
    end_sites: tuple = ()

    def __post_init__(self):
        parents = np.asarray(self.parents, dtype=np.int64)
        offsets = np.asarray(self.offsets, dtype=np.float64)
        n = len(self.names)
        if parents.shape != (n,) or offsets.shape != (n, 3) or len(self.channels) != n:
            raise MotionError(
                f"skeleton arrays disagree: {n} names, parents {parents.shape}, "
                f"offsets {offsets.shape}, {len(self.channels)} channel lists"
            )
        if n and (parents[0] != -1 or np.any(parents >= np.arange(n))):
            raise MotionError("skeleton joints must be ordered parents before children")
        if len(set(self.names)) != n:
            dupes = sorted({x for x in self.names if list(self.names).count(x) > 1})
            raise MotionError(f"duplicate joint names: {dupes}")
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "channels", tuple(tuple(c) for c in self.channels))
        object.__setattr__(self, "end_sites", tuple(self.end_sites))

    @property
    def n_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of joint ``name``; :class:`MotionError` naming close matches if absent."""
        try:
            return self.names.index(name)
        except ValueError:
            raise MotionError(f"no joint {name!r} in skeleton ({', '.join(self.names[:8])}, ...)") from None

    def children(self, j: int) -> list[int]:
        return [int(c) for c in np.flatnonzero(self.parents == j)]

    def has_position_channels(self) -> np.ndarray:
        """Boolean mask, shape (J,): joints whose source had position channels."""
        return np.array([any(c in POSITION_CHANNELS for c in ch) for ch in self.channels])

    def rotation_order(self, j: int) -> str:
        """The joint's Euler order as an intrinsic scipy sequence, e.g. ``"ZXY"`` ('' if none)."""
        return "".join(c[0] for c in self.channels[j] if c in ROTATION_CHANNELS)

    def bone_lengths(self) -> np.ndarray:
        """Length of each joint's offset, shape (J,), metres."""
        return np.linalg.norm(self.offsets, axis=1)

    def scaled(self, factor: float) -> Skeleton:
        """The same skeleton with every length multiplied by ``factor``."""
        return replace(
            self,
            offsets=self.offsets * factor,
            end_sites=tuple(EndSite(e.parent, e.offset * factor) for e in self.end_sites),
        )

    def subset(self, keep: Sequence[int]) -> Skeleton:
        """The skeleton restricted to joints ``keep`` (an ancestor-closed, sorted index list).

        A removed joint's offset is not folded into its children: :func:`select_joints`
        only removes leaves and whole subtrees, which needs no folding.
        """
        keep = [int(k) for k in keep]
        remap = {old: new for new, old in enumerate(keep)}
        parents = []
        for old in keep:
            p = int(self.parents[old])
            if p != -1 and p not in remap:
                raise MotionError(f"joint {self.names[old]!r} kept without its parent {self.names[p]!r}")
            parents.append(remap.get(p, -1))
        return Skeleton(
            names=tuple(self.names[k] for k in keep),
            parents=np.array(parents),
            offsets=self.offsets[keep],
            channels=tuple(self.channels[k] for k in keep),
            end_sites=tuple(EndSite(remap[e.parent], e.offset) for e in self.end_sites if e.parent in remap),
        )

    def renamed(self, mapping: dict) -> Skeleton:
        """The skeleton with joints renamed through ``mapping`` (unmapped names kept)."""
        return replace(self, names=tuple(mapping.get(n, n) for n in self.names))


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Flip signs so that consecutive quaternions lie in one hemisphere.

    Parameters
    ----------
    q : ndarray, shape (F, ..., 4)
        Unit quaternions over frames (axis 0).

    Returns
    -------
    ndarray, same shape: ``w >= 0`` at frame 0 and ``q[t] . q[t-1] >= 0`` after.
    """
    q = np.array(q, dtype=np.float64, copy=True)
    if len(q) == 0:
        return q
    first = np.where(q[:1, ..., 3:4] < 0, -1.0, 1.0)
    q[:1] *= first
    if len(q) > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1, keepdims=True)
        steps = np.where(dots < 0, -1.0, 1.0)
        q[1:] *= np.cumprod(steps, axis=0)
    return q


@dataclass
class Motion:
    """A skeleton and its per-frame local transforms.

    Attributes
    ----------
    skeleton : Skeleton
    rotations : ndarray, shape (F, J, 4)
        Local joint rotations, unit quaternions ``(x, y, z, w)``.
    translations : ndarray, shape (F, J, 3)
        Local joint translations, metres (the offset for joints without position channels).
    frame_rate : float
        Frames per second.
    metadata : dict
        Provenance: source, units, normalization steps (JSON-serializable).
    """

    skeleton: Skeleton
    rotations: np.ndarray
    translations: np.ndarray
    frame_rate: float
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.rotations = np.asarray(self.rotations, dtype=np.float64)
        self.translations = np.asarray(self.translations, dtype=np.float64)
        j = self.skeleton.n_joints
        if self.rotations.ndim != 3 or self.rotations.shape[1:] != (j, 4):
            raise MotionError(f"rotations must be (frames, {j}, 4), got {self.rotations.shape}")
        if self.translations.shape != self.rotations.shape[:2] + (3,):
            raise MotionError(
                f"translations must be {self.rotations.shape[:2] + (3,)}, got {self.translations.shape}"
            )
        if not (np.isfinite(self.frame_rate) and self.frame_rate > 0):
            raise MotionError(f"frame rate must be positive, got {self.frame_rate}")

    @property
    def n_frames(self) -> int:
        return self.rotations.shape[0]

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return max(self.n_frames - 1, 0) / self.frame_rate

    @property
    def times(self) -> np.ndarray:
        """Time of each frame in seconds, shape (F,)."""
        return np.arange(self.n_frames) / self.frame_rate

    @property
    def root_translation(self) -> np.ndarray:
        """Translation of the first root joint, shape (F, 3), metres."""
        return self.translations[:, 0]

    def world_quaternions(self) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: world rotations (quaternions) and positions of every joint.

        Returns
        -------
        rotations : ndarray, shape (F, J, 4)
        positions : ndarray, shape (F, J, 3), metres
        """
        wq, wp = self._forward_kinematics()
        return np.ascontiguousarray(wq.transpose(2, 0, 1)), np.ascontiguousarray(wp.transpose(2, 0, 1))

    def _forward_kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (J, 4, F) and positions (J, 3, F): components as contiguous (F,)
        rows, composed joint by joint in closed form. Twice as fast as (F, 4) rows whose
        components are strided (20,000 frames of 31 joints: 38 against 88 ms)."""
        local = np.ascontiguousarray(self.rotations.transpose(1, 2, 0))
        trans = np.ascontiguousarray(self.translations.transpose(1, 2, 0))
        wq = np.empty_like(local)
        wp = np.empty_like(trans)
        for k, p in enumerate(self.skeleton.parents):
            if p < 0:
                wq[k], wp[k] = local[k], trans[k]
                continue
            px, py, pz, pw = wq[p]
            qx, qy, qz, qw = local[k]
            out = wq[k]
            out[0] = pw * qx + px * qw + py * qz - pz * qy
            out[1] = pw * qy - px * qz + py * qw + pz * qx
            out[2] = pw * qz + px * qy - py * qx + pz * qw
            out[3] = pw * qw - px * qx - py * qy - pz * qz
            # the parent's rotation applied to the local translation: v + w t + u x t, t = 2 u x v
            vx, vy, vz = trans[k]
            tx, ty, tz = 2.0 * (py * vz - pz * vy), 2.0 * (pz * vx - px * vz), 2.0 * (px * vy - py * vx)
            base, pos = wp[p], wp[k]
            pos[0] = base[0] + vx + pw * tx + (py * tz - pz * ty)
            pos[1] = base[1] + vy + pw * ty + (pz * tx - px * tz)
            pos[2] = base[2] + vz + pw * tz + (px * ty - py * tx)
        return wq, wp

    def world_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: world rotation matrices and positions of every joint.

        Returns
        -------
        rotations : ndarray, shape (F, J, 3, 3)
        positions : ndarray, shape (F, J, 3), metres
        """
        q, p = self.world_quaternions()
        return quaternion.to_matrix(q), p

    def joint_positions(self) -> np.ndarray:
        """World positions of every joint, shape (F, J, 3), metres."""
        return np.ascontiguousarray(self._forward_kinematics()[1].transpose(2, 0, 1))


    def end_site_positions(self) -> np.ndarray:
        """World positions of every end site, shape (F, E, 3), metres."""
        rot, pos = self.world_transforms()
        if not self.skeleton.end_sites:
            return np.zeros((self.n_frames, 0, 3))
        return np.stack(
            [pos[:, e.parent] + rot[:, e.parent] @ e.offset for e in self.skeleton.end_sites], axis=1
        )

    def euler_degrees(self, j: int, order: str | None = None) -> np.ndarray:
        """Joint ``j``'s rotation as Euler angles in degrees, shape (F, 3), unwrapped over time.

        ``order`` is an intrinsic scipy sequence (default: the joint's own channel order,
        or ``"ZXY"`` for joints that had no rotation channels).
        """
        order = order or self.skeleton.rotation_order(j) or "ZXY"
        if len(order) != 3:
            raise MotionError(f"Euler order must have 3 axes, got {order!r}")
        angles = Rotation.from_quat(self.rotations[:, j]).as_euler(order, degrees=True)
        return np.degrees(np.unwrap(np.radians(angles), axis=0))

    def with_frames(self, index: slice | np.ndarray) -> Motion:
        """The motion restricted to some frames (same skeleton, frame rate and metadata)."""
        return Motion(self.skeleton, self.rotations[index], self.translations[index],
                      self.frame_rate, dict(self.metadata))
