"""Vectorized unit-quaternion algebra for the hot paths (BVH conversion, forward kinematics).

Quaternions are scipy's scalar-last ``(x, y, z, w)``. scipy's ``Rotation`` remains the
reference (and is used wherever speed does not matter); these functions exist because
building a ``Rotation`` from 600,000 Euler triples costs about 0.7 s here, several times
the whole rest of a BVH normalization, while composing per-axis half-angle quaternions
in numpy costs a few milliseconds per joint. Tests check them against scipy on real files.
"""

from __future__ import annotations

import numpy as np

_AXIS = {"X": 0, "Y": 1, "Z": 2}


def multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p * q`` of quaternion arrays ``(..., 4)`` (rotation q, then p)."""
    px, py, pz, pw = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qx, qy, qz, qw = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(np.broadcast_shapes(p.shape, q.shape))
    out[..., 0] = pw * qx + px * qw + py * qz - pz * qy
    out[..., 1] = pw * qy - px * qz + py * qw + pz * qx
    out[..., 2] = pw * qz + px * qy - py * qx + pz * qw
    out[..., 3] = pw * qw - px * qx - py * qy - pz * qz
    return out


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)``."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    # v' = v + w t + u x t with t = 2 u x v (component-wise: np.cross is slow on small rows)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    out = np.empty(np.broadcast_shapes(q.shape[:-1], v.shape[:-1]) + (3,))
    out[..., 0] = vx + w * tx + (y * tz - z * ty)
    out[..., 1] = vy + w * ty + (z * tx - x * tz)
    out[..., 2] = vz + w * tz + (x * ty - y * tx)
    return out


def conjugate(q: np.ndarray) -> np.ndarray:
    """The inverse of unit quaternions."""
    out = np.array(q, dtype=np.float64, copy=True)
    out[..., :3] *= -1.0
    return out


def from_euler(order: str, angles_deg: np.ndarray) -> np.ndarray:
    """Quaternions of intrinsic Euler rotations, as ``Rotation.from_euler(order, ...)`` with
    an upper-case (intrinsic) ``order`` of 1 to 3 axes.

    Parameters
    ----------
    order : str
        Axes in application order, e.g. ``"ZXY"`` means ``Rz(a) Rx(b) Ry(c)``.
    angles_deg : ndarray, shape (F, len(order))
        Angles in degrees.

    Returns
    -------
    ndarray, shape (F, 4)
    """
    angles = np.asarray(angles_deg, dtype=np.float64)
    half = np.radians(angles) * 0.5
    s, c = np.sin(half), np.cos(half)
    # Component arrays, each (F,) and contiguous, multiplied on the right by one axis
    # quaternion (sin e_axis, cos) at a time in closed form: a third of the general product's
    # arithmetic, and no strided (F, 4) columns.
    x = np.zeros(len(angles))
    y = np.zeros(len(angles))
    z = np.zeros(len(angles))
    w = np.ones(len(angles))
    for i, axis in enumerate(order):
        si, ci = s[:, i], c[:, i]
        if axis == "X":
            x, y, z, w = w * si + x * ci, y * ci + z * si, z * ci - y * si, w * ci - x * si
        elif axis == "Y":
            x, y, z, w = x * ci - z * si, w * si + y * ci, x * si + z * ci, w * ci - y * si
        else:
            x, y, z, w = x * ci + y * si, y * ci - x * si, w * si + z * ci, w * ci - z * si
    return np.stack([x, y, z, w], axis=1)


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)``."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - z * w)
    m[..., 0, 2] = 2 * (x * z + y * w)
    m[..., 1, 0] = 2 * (x * y + z * w)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - x * w)
    m[..., 2, 0] = 2 * (x * z - y * w)
    m[..., 2, 1] = 2 * (y * z + x * w)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m
