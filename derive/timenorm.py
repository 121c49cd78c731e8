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


# What segments are compared by (embed_segments' ``features``): see :func:`clip_features`.
FEATURE_KINDS = ("positions", "angles")


def clip_features(motion, dofs: str, include_root: bool, features: str = "positions"):
    """One clip's feature view for comparing segments.

    ``positions``: joint positions in the body's frame and the pelvis's travel
    (:func:`pdbv.ingest.body_frame_view`), the default: held out by style on the Bandai Namco
    takes it groups and classifies better than joint angles (benchmarks/README.md).
    ``angles``: joint angles (exponential map), the seed's features, with the roots'
    global position and orientation when ``include_root``.
    """
    from pdbv.ingest import body_frame_view, feature_view, preset_joints

    joints = preset_joints(motion.skeleton, dofs, motion.metadata)
    if features == "positions":
        return body_frame_view(motion, joints=joints)
    if features == "angles":
        return feature_view(motion, joints=joints, include_root=include_root)
    raise DeriveError(f"unknown segment features {features!r} (one of {', '.join(FEATURE_KINDS)})")


def segment_matrix(motions: dict, segments: dict, dofs: str, include_root: bool, length: int, features: str):
    """Time-normalized segments of every clip, in clip order then time order.

    Parameters
    ----------
    motions : {clip: Motion}
    segments : {clip: table with ``start`` and ``end`` columns (frames)}
    dofs : str
        A DOF preset (``full``, ``body``, ``upper-body``) of :func:`pdbv.ingest.preset_joints`.
    include_root : bool
    length : int
        Samples per segment.
    features : str
        ``angles`` (what the vocabulary's trajectories are made of) or ``positions``
        (:func:`clip_features`).

    Returns
    -------
    X : ndarray, shape (N_s, length * D)
    clips : ndarray of str, shape (N_s,)
    starts, ends : list of int
    dof_names : list of str
    views : {clip: FeatureView}
    """
    from .segmentation import Interval

    rows, clip_col, start_col, end_col, views = [], [], [], [], {}
    dof_names = None
    for member, table in sorted(segments.items()):
        if member not in motions:
            raise DeriveError(f"segments of {member!r} have no motion")
        motion = motions[member]
        view = clip_features(motion, dofs, include_root, features)
        if dof_names is not None and view.dof_names != dof_names:
            raise DeriveError(f"clip {member!r} has DOF {view.dof_names[:3]}... unlike the other clips "
                              f"({dof_names[:3]}...): derive needs one skeleton per dataset")
        dof_names = view.dof_names
        views[member] = view
        ivs = [Interval(member, a, b) for a, b in zip(table.column("start").to_pylist(),
                                                      table.column("end").to_pylist(), strict=True)]
        matrix, _ = time_normalize(view.values, ivs, length, view.dof_names)
        rows.append(matrix)
        clip_col += [member] * len(ivs)
        start_col += [iv.start for iv in ivs]
        end_col += [iv.end for iv in ivs]
    if not rows:
        raise DeriveError("no segments to embed")
    return np.vstack(rows), np.array(clip_col), start_col, end_col, dof_names, views


def take_matrix(views: dict, length: int) -> np.ndarray:
    """Every clip's features time-normalised as one segment, in clip order.

    Parameters
    ----------
    views : {clip: FeatureView}
        As :func:`segment_matrix` returns them.
    length : int
        Samples per take.

    Returns
    -------
    ndarray, shape (T, length * D)
    """
    from .segmentation import Interval

    rows = [time_normalize(views[c].values, [Interval(c, 0, len(views[c].values))], length, views[c].dof_names)[0]
            for c in sorted(views)]
    if not rows:
        raise DeriveError("no takes")
    return np.vstack(rows)


def _samples(X: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows of time-normalised segments (N, length * D) as floats, and as (N, length, D)."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or length < 1 or X.shape[1] % length:
        raise DeriveError(f"segments of shape {X.shape} are not rows of {length} samples")
    return X, X.reshape(len(X), length, -1)


def balance_posture(X: np.ndarray, length: int) -> np.ndarray:
    """Time-normalised segments as their motion about their mean pose plus that mean pose,
    scaled so that the two parts spread equally over the segments.

    A segment of ``length`` samples, compared sample by sample, counts a difference of mean
    pose ``length`` times and its motion once per sample; a performer's style bends the
    posture (a stoop, a lean) more than the movement a skill is made of. Here the mean pose
    is scaled by the RMS of the motion (every sample's deviation from its segment's mean)
    over the RMS of the mean poses about their own mean, so that each part weighs what its
    spread does (as positions and angles together are each divided by their RMS). Distances
    are unchanged by a pose common to every segment.

    Parameters
    ----------
    X : ndarray, shape (N, length * D)
        Rows as :func:`segment_matrix` lays them out (samples, then DOF).
    length : int
        Samples per segment.

    Returns
    -------
    ndarray, shape (N, length * D)
    """
    X, Z = _samples(X, length)
    mean = Z.mean(axis=1, keepdims=True)
    motion = Z - mean
    spread = float(np.sqrt(np.mean((mean - mean.mean(axis=0, keepdims=True)) ** 2)))
    scale = float(np.sqrt(np.mean(motion ** 2))) / spread if spread > 0 else 1.0
    return (motion + scale * mean).reshape(X.shape)


def motion_shape(X: np.ndarray, length: int) -> np.ndarray:
    """Time-normalised segments as the shape of their motion alone: each segment's samples
    about its own mean pose, divided by their RMS.

    Neither the posture a segment holds nor how large its movement is counts, only the
    movement's course: a style that makes a wave wider, or holds the arm higher, leaves it
    the same. A segment that does not move stays at zero.

    Parameters
    ----------
    X : ndarray, shape (N, length * D)
        Rows as :func:`segment_matrix` lays them out (samples, then DOF).
    length : int
        Samples per segment.

    Returns
    -------
    ndarray, shape (N, length * D)
        Every row of unit RMS (or zero).
    """
    X, Z = _samples(X, length)
    motion = (Z - Z.mean(axis=1, keepdims=True)).reshape(X.shape)
    rms = np.sqrt(np.mean(motion ** 2, axis=1, keepdims=True))
    # Below a millionth of the largest segment's spread a segment holds still.
    still = rms <= 1e-6 * max(float(rms.max(initial=0.0)), 1e-300)
    return np.where(still, 0.0, motion / np.where(still, 1.0, rms))
