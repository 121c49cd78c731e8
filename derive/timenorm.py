"""Time normalization of segments (seed 4.2): a cubic spline per DOF per segment, sampled
at ``l`` uniform times, gives every segment the same dimension ``l x N_dof``."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.interpolate import CubicSpline

from .errors import DeriveError


def time_normalize(values: np.ndarray, intervals: Sequence, length: int = 100,
                   dof_names: Sequence[str] | None = None) -> tuple[np.ndarray, list[str]]:
    """Resample each segment of one clip to ``length`` samples.

    Parameters
    ----------
    values : ndarray, shape (F, D)
        The clip's features (joint angles).
    intervals : sequence of objects with ``start`` and ``end``
        Frame intervals ``[start, end)`` within the clip.
    length : int
        Samples per segment, ``l`` (seed default 100).
    dof_names : sequence of str, optional

    Returns
    -------
    matrix : ndarray, shape (N_s, length * D)
        Row-major per segment: sample 0's D values, then sample 1's, ...
    names : list of str
        ``"<dof>@<k>"`` for each column.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2:
        raise DeriveError(f"features must be (frames, dof), got {values.shape}")
    if length < 2:
        raise DeriveError(f"time-normalization length must be at least 2, got {length}")
    if not np.isfinite(values).all():
        raise DeriveError("features contain NaN or infinity")
    d = values.shape[1]
    rows = []
    grid = np.linspace(0.0, 1.0, length)
    for iv in intervals:
        seg = values[iv.start:iv.end]
        if len(seg) < 2:
            raise DeriveError(f"segment {iv.start}-{iv.end} has {len(seg)} frame(s); time normalization needs 2")
        t = np.linspace(0.0, 1.0, len(seg))
        spline = CubicSpline(t, seg, axis=0, bc_type="natural") if len(seg) >= 3 else None
        sampled = spline(grid) if spline is not None else seg[0] + np.outer(grid, seg[1] - seg[0])
        rows.append(sampled.reshape(-1))
    names = [f"{n}@{k}" for k in range(length) for n in (dof_names or [f"dof{i}" for i in range(d)])]
    return np.array(rows).reshape(len(rows), length * d), names
