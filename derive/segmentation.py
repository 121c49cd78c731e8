"""Segmentation of motion streams (Jenkins 2003, section 4.2).

Three methods, each returning frame intervals ``[start, end)`` per clip:

- :func:`segment_manual` from ``.seg`` intervals (4.2.1);
- :func:`segment_zfunction`, the "stop detector" (4.2.2): boundaries where the low-pass
  filtered z-function crosses a global threshold (seed: 2 x mean);
- :func:`segment_kinematic_centroid`, "swing detection" (4.2.3, eq. 4.2-4.3), one kinematic
  substructure after another, each pass re-segmenting the previous pass's segments, with an
  optional final idle-detection pass.

A dataset of many clips is one stream whose clip boundaries are hard segment boundaries:
every function works per clip and nothing links across clips.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import DeriveError
from .zfunction import z_function

# Kinematic substructures by canonical joint name; the first joint is the base marker.
SUBSTRUCTURES = {
    "right_arm": ("right_shoulder", "right_elbow", "right_wrist"),
    "left_arm": ("left_shoulder", "left_elbow", "left_wrist"),
    "torso_head": ("pelvis", "spine", "chest", "neck", "head"),
    "legs": ("pelvis", "left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle"),
    # One leg at a time: the centroid of both legs barely moves against the pelvis in a walk
    # (the legs' swings cancel), one leg's swings forward and back with every step.
    "right_leg": ("right_hip", "right_knee", "right_ankle"),
    "left_leg": ("left_hip", "left_knee", "left_ankle"),
}


@dataclass(frozen=True)
class Interval:
    """Frames ``[start, end)`` of one clip."""

    clip: str
    start: int
    end: int

    @property
    def length(self) -> int:
        return self.end - self.start


def _check_lengths(n_frames: int, clip: str, min_frames: int = 2) -> None:
    if n_frames < min_frames:
        raise DeriveError(f"clip {clip!r} has {n_frames} frame(s); segmentation needs at least {min_frames}")


def intervals_from_boundaries(clip: str, n_frames: int, boundaries: Sequence[int], min_length: int = 1) -> list[Interval]:
    """Intervals between boundary frames (clip start and end added).

    A boundary closer than ``min_length`` frames to the previous kept one (or to the clip's
    end) is dropped, so no segment is shorter than ``min_length`` (unless the clip is).
    """
    kept = [0]
    for cut in sorted({int(b) for b in boundaries if 0 < b < n_frames}):
        if cut - kept[-1] >= min_length and n_frames - cut >= min_length:
            kept.append(cut)
    edges = [*kept, n_frames]
    return [Interval(clip, a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def segment_manual(clip: str, n_frames: int, segments: Sequence) -> list[Interval]:
    """Intervals from ``.seg`` segments (``ingest.Segment``), checked against the clip length."""
    out = []
    for s in segments:
        if s.end > n_frames:
            raise DeriveError(f"clip {clip!r}: manual segment {s.start} {s.end} ends past its {n_frames} frames")
        out.append(Interval(clip, int(s.start), int(s.end)))
    if not out:
        raise DeriveError(f"clip {clip!r}: no manual segments")
    return out


@dataclass
class ZFunctionParams:
    """Parameters of z-function segmentation (seed 4.2.2).

    Attributes
    ----------
    lowpass_hz : float or None
        Cut-off of the low-pass filter applied to z (Hz); None for none.
    threshold_stat : str
        ``mean``, ``median`` or ``max`` of z over the clip.
    threshold_factor : float
        Threshold = factor x statistic (seed: 2 x mean).
    min_length : int
        Shortest segment in frames; shorter ones merge into their neighbour.
    """

    lowpass_hz: float | None = 3.0
    threshold_stat: str = "mean"
    threshold_factor: float = 2.0
    min_length: int = 5


def segment_zfunction(clip: str, angles: np.ndarray, frame_rate: float, params: ZFunctionParams | None = None
                      ) -> tuple[list[Interval], np.ndarray, float]:
    """Z-function segmentation of one clip.

    Parameters
    ----------
    clip : str
    angles : ndarray, shape (F, D)
        Joint angles in radians.
    frame_rate : float
    params : ZFunctionParams

    Returns
    -------
    intervals : list of Interval
    z : ndarray, shape (F,)
        The (filtered) z-function, rad^2/s^2.
    threshold : float
    """
    params = params or ZFunctionParams()
    angles = np.asarray(angles, dtype=np.float64)
    _check_lengths(len(angles), clip, 3)
    if not np.isfinite(angles).all():
        raise DeriveError(f"clip {clip!r}: joint angles contain NaN or infinity")
    stats = {"mean": np.mean, "median": np.median, "max": np.max}
    if params.threshold_stat not in stats:
        raise DeriveError(f"threshold_stat must be one of {', '.join(stats)}, got {params.threshold_stat!r}")
    try:
        z = z_function(angles, frame_rate, params.lowpass_hz)
    except ValueError as exc:
        raise DeriveError(f"clip {clip!r}: {exc}") from None
    threshold = params.threshold_factor * float(stats[params.threshold_stat](z))
    if threshold <= 0:  # motionless clip: no strokes to detect
        return [Interval(clip, 0, len(angles))], z, threshold
    above = z > threshold
    crossings = np.flatnonzero(above[1:] != above[:-1]) + 1
    return intervals_from_boundaries(clip, len(angles), crossings, params.min_length), z, threshold


@dataclass
class KinematicCentroidParams:
    """Parameters of Kinematic Centroid Segmentation (seed 4.2.3, eq. 4.3).

    Attributes
    ----------
    substructures : list of str
        Presets (``right_arm``, ``left_arm``, ``right_leg``, ``left_leg``, ``torso_head``,
        ``legs``) processed in turn. Default: the four limbs, so that steps cut locomotion as
        arm swings cut gestures (held out by style on the Bandai Namco takes: locomotion
        classified 0.867 against 0.829 with the arms alone, gestures 0.817 against 0.800;
        benchmarks/README.md); the seed: right arm, then left arm.
    tau : float
        Threshold on the centroid distance ``m_d`` before a boundary may be placed, metres.
    epsilon : int
        Half-width of the window in which the boundary must be the maximum of ``m_d``, frames.
    min_length : int
        Shortest segment in frames.
    idle_pass : bool
        Finally split idle stretches (all end effectors slower than ``idle_speed``) of at
        least ``idle_min_frames`` off the segments' ends.
    idle_speed : float
        Metres per second.
    idle_min_frames : int
    """

    substructures: list = field(default_factory=lambda: ["right_arm", "left_arm", "right_leg", "left_leg"])
    tau: float = 0.1
    epsilon: int = 10
    min_length: int = 5
    idle_pass: bool = False
    idle_speed: float = 0.05
    idle_min_frames: int = 15


def centroid_distance(base: np.ndarray, centroid: np.ndarray, start: int) -> np.ndarray:
    """Eq. 4.2: ``m_d(t) = |(c(t) - b(t)) - (c(t_a) - b(t_a))|`` for ``t >= t_a``."""
    rel = centroid[start:] - base[start:]
    return np.linalg.norm(rel - rel[0], axis=1)


def _kcs_boundaries(base: np.ndarray, centroid: np.ndarray, start: int, end: int, tau: float, epsilon: int) -> list[int]:
    """Boundaries of one substructure inside ``[start, end)`` (eq. 4.3), greedily."""
    out = []
    a = start
    while a < end - 1:
        md = centroid_distance(base[:end], centroid[:end], a)
        over = np.flatnonzero(md >= tau)  # m_d(t_a) = 0, so this is m_d(t) - m_d(t_a) >= tau
        if len(over) == 0:
            break
        t = int(over[0])
        boundary = None
        while t < len(md):
            lo, hi = max(0, t - epsilon), min(len(md), t + epsilon + 1)
            if md[t] >= md[lo:hi].max():
                boundary = t
                break
            t += 1
        if boundary is None or a + boundary >= end - 1:
            break
        b = a + max(boundary, 1)
        out.append(b)
        a = b
    return out


def segment_kinematic_centroid(clip: str, positions: dict[str, np.ndarray], frame_rate: float,
                               params: KinematicCentroidParams | None = None,
                               end_effectors: np.ndarray | None = None) -> list[Interval]:
    """Kinematic Centroid Segmentation of one clip.

    Parameters
    ----------
    clip : str
    positions : dict of str to ndarray (F, 3)
        World positions (metres) by canonical joint name; at least the joints of the
        chosen substructures.
    frame_rate : float
    params : KinematicCentroidParams
    end_effectors : ndarray (F, E, 3), optional
        For the idle pass.
    """
    params = params or KinematicCentroidParams()
    n = len(next(iter(positions.values())))
    _check_lengths(n, clip, 3)
    intervals = [Interval(clip, 0, n)]
    for name in params.substructures:
        if name not in SUBSTRUCTURES:
            raise DeriveError(f"unknown substructure {name!r} (presets: {', '.join(SUBSTRUCTURES)})")
        joints = [j for j in SUBSTRUCTURES[name] if j in positions]
        if len(joints) < 2 or SUBSTRUCTURES[name][0] not in positions:
            raise DeriveError(f"clip {clip!r}: substructure {name!r} needs joints {SUBSTRUCTURES[name]}; "
                              f"have {sorted(positions)}")
        base = positions[joints[0]]
        centroid = np.mean([positions[j] for j in joints], axis=0)
        if not (np.isfinite(base).all() and np.isfinite(centroid).all()):
            raise DeriveError(f"clip {clip!r}: joint positions contain NaN or infinity")
        refined = []
        for iv in intervals:
            cuts = _kcs_boundaries(base, centroid, iv.start, iv.end, params.tau, params.epsilon)
            edges = [iv.start, *cuts, iv.end]
            refined.extend(Interval(clip, a, b) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a)
        intervals = _merge_short(refined, params.min_length)
    if params.idle_pass and end_effectors is not None:
        intervals = _split_idle(intervals, end_effectors, frame_rate, params)
    return intervals


def _merge_short(intervals: list[Interval], min_length: int) -> list[Interval]:
    out: list[Interval] = []
    for iv in intervals:
        if out and iv.length < min_length or out and out[-1].length < min_length:
            out[-1] = Interval(iv.clip, out[-1].start, iv.end)
        else:
            out.append(iv)
    return out


def _split_idle(intervals: list[Interval], end_effectors: np.ndarray, frame_rate: float,
                params: KinematicCentroidParams) -> list[Interval]:
    speed = np.zeros(len(end_effectors))
    if len(end_effectors) > 1:
        speed[1:] = np.linalg.norm(np.diff(end_effectors, axis=0), axis=-1).max(axis=1) * frame_rate
    idle = speed < params.idle_speed
    out = []
    for iv in intervals:
        cuts = []
        s, e = iv.start, iv.end
        lead = 0
        while s + lead < e and idle[s + lead]:
            lead += 1
        trail = 0
        while e - 1 - trail > s + lead and idle[e - 1 - trail]:
            trail += 1
        if lead >= params.idle_min_frames and e - (s + lead) >= params.min_length:
            cuts.append(s + lead)
        if trail >= params.idle_min_frames and (e - trail) - (cuts[-1] if cuts else s) >= params.min_length:
            cuts.append(e - trail)
        edges = [s, *cuts, e]
        out.extend(Interval(iv.clip, a, b) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a)
    return out
