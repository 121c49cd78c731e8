"""Synthetic streams with known structure, for tests and benchmarks.

:func:`abc_stream` follows the seed's reaching example (3.3): primitives A, B and C are
out-and-back movements, each in its own pair of DOF, performed in the order
A -> B -> C -> A -> ... Each cycle has its own extent (as a reach to a new target sets the
extent of the moves that follow it), drawn over a wide range, with a little jitter per
primitive. Large and small performances of one primitive are spatially *distal* (distal
correspondence is needed to group them), while small performances of different primitives
all stay near the rest posture and are spatially *proximal* (they need disambiguation by
what follows them).
"""

from __future__ import annotations

import numpy as np

from .errors import DeriveError


def abc_stream(n_cycles: int = 30, frames_per_segment: int = 40, amplitude: tuple[float, float] = (0.15, 2.0),
               n_dof: int = 6, noise: float = 0.005, n_clips: int = 1, jitter: float = 0.1, seed: int = 0):
    """A joint-angle stream of A -> B -> C cycles.

    Parameters
    ----------
    n_cycles : int
        Cycles per clip.
    frames_per_segment : int
        Frames of each primitive performance (jittered by up to 20%).
    amplitude : (float, float)
        Range of the peak angle (radians), drawn uniformly per cycle.
    jitter : float
        Relative variation of each primitive's amplitude around its cycle's.
    n_dof : int
        At least 6 (two DOF per primitive).
    noise : float
        Standard deviation of added noise (radians).
    n_clips : int
    seed : int

    Returns
    -------
    angles : ndarray, shape (F, n_dof)
    clip_of_frame : ndarray of int, shape (F,)
    intervals : list of (clip, start, end)
        Segment boundaries (the true ones), frames within each clip.
    truth : ndarray of int
        The primitive (0 = A, 1 = B, 2 = C) of each segment.
    """
    if n_dof < 6:
        raise DeriveError("abc_stream needs at least 6 DOF")
    rng = np.random.default_rng(seed)
    frames, clip_of_frame, intervals, truth = [], [], [], []
    for clip in range(n_clips):
        t0 = 0
        for _ in range(n_cycles):
            extent = rng.uniform(*amplitude)
            for prim in range(3):
                n = int(frames_per_segment * rng.uniform(0.8, 1.2))
                s = np.linspace(0.0, 1.0, n)
                a = extent * rng.uniform(1 - jitter, 1 + jitter)
                seg = np.zeros((n, n_dof))
                bump = np.sin(np.pi * s)  # out and back: starts and ends at rest
                seg[:, 2 * prim] = a * bump
                seg[:, 2 * prim + 1] = 0.5 * a * np.sin(2 * np.pi * s)
                seg += rng.normal(0.0, noise, seg.shape)
                frames.append(seg)
                clip_of_frame.append(np.full(n, clip))
                intervals.append((clip, t0, t0 + n))
                truth.append(prim)
                t0 += n
    return np.vstack(frames), np.concatenate(clip_of_frame), intervals, np.array(truth)
