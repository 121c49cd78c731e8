"""Classification and imitation through a vocabulary (Jenkins 2003, 6.2).

- :func:`trajectory_encoding` (6.2.1): at every decision interval each primitive predicts
  ``horizon`` frames from the observed posture; the match operator is the Euclidean distance
  between predicted and observed end-effector positions (hands by default; joint space as
  an option); the best primitive wins the interval. The encoded trajectory is the winners'
  predictions laid end to end.
- :func:`controller_encoding` (6.2.2): the winners with adjacent repeats merged.
- :func:`execute_controller`: run each primitive of a controller string to the end of its
  flowfield, in turn, from an initial posture.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import SynthesizeError

Positions = Callable[[np.ndarray], np.ndarray]


@dataclass
class Encoding:
    """The result of :func:`trajectory_encoding`.

    Attributes
    ----------
    starts : ndarray (I,)
        First frame of each decision interval.
    labels : ndarray (I,)
        Winning primitive per interval (-1: no primitive's flowfield covers the posture).
    scores : ndarray (I, G)
        Match distance of every primitive (inf where it cannot predict), in the match space's units.
    encoded : ndarray (F, D)
        The winners' predictions laid end to end (the observed posture where none won).
    primitives : list of int
        Column order of ``scores``.
    """

    starts: np.ndarray
    labels: np.ndarray
    scores: np.ndarray
    encoded: np.ndarray
    primitives: list


def _predict(ff, x: np.ndarray, steps: int, step_length: float | None) -> np.ndarray | None:
    out = []
    prev = step_length
    for _ in range(steps):
        p = ff.predict(x, prev)
        if p.dead_end:
            return None
        prev = float(np.linalg.norm(p.posture - x)) or prev
        x = p.posture
        out.append(x)
    return np.array(out)


def trajectory_encoding(observed: np.ndarray, flowfields: Mapping[int, object], interval: int = 10,
                        horizon: int = 10, positions: Positions | None = None) -> Encoding:
    """Encode an observed posture sequence with a vocabulary.

    Parameters
    ----------
    observed : ndarray (F, D)
        Joint-angle postures, the vocabulary's feature space.
    flowfields : mapping of primitive -> Flowfield
    interval : int
        Decision interval, frames.
    horizon : int
        Frames each primitive predicts ahead at a decision.
    positions : callable, optional
        Maps postures (N, D) to end-effector positions (N, E, 3) in metres; the match is then
        the mean end-effector distance (metres). None matches in joint space.
    """
    observed = np.asarray(observed, dtype=np.float64)
    if interval < 1 or horizon < 1:
        raise SynthesizeError("interval and horizon must be at least 1 frame")
    prims = sorted(flowfields)
    starts = np.arange(0, max(len(observed) - 1, 1), interval)
    scores = np.full((len(starts), len(prims)), np.inf)
    labels = np.full(len(starts), -1)
    encoded = observed.copy()
    predictions: dict[tuple[int, int], np.ndarray] = {}
    for i, t in enumerate(starts):
        h = min(horizon, len(observed) - 1 - t)
        if h < 1:
            break
        target = observed[t + 1:t + 1 + h]
        step = float(np.linalg.norm(observed[t + 1] - observed[t])) if t + 1 < len(observed) else None
        target_pos = positions(target) if positions else None
        for j, p in enumerate(prims):
            pred = _predict(flowfields[p], observed[t], h, step)
            if pred is None:
                continue
            predictions[(i, j)] = pred
            if positions:
                scores[i, j] = float(np.mean(np.linalg.norm(positions(pred) - target_pos, axis=-1)))
            else:
                scores[i, j] = float(np.mean(np.linalg.norm(pred - target, axis=-1)))
        if np.isfinite(scores[i]).any():
            j = int(np.argmin(scores[i]))
            labels[i] = prims[j]
            n = min(interval, h)
            encoded[t + 1:t + 1 + n] = predictions[(i, j)][:n]
    return Encoding(starts, labels, scores, encoded, prims)


def controller_encoding(labels: Sequence[int]) -> list[int]:
    """The label string with adjacent repeats merged (unknown intervals, -1, dropped)."""
    out: list[int] = []
    for label in labels:
        if label < 0:
            continue
        if not out or out[-1] != label:
            out.append(int(label))
    return out


def execute_controller(controller: Sequence[int], flowfields: Mapping[int, object], start: np.ndarray,
                       max_steps: int = 500) -> tuple[np.ndarray, np.ndarray, dict | None]:
    """Run each primitive of ``controller`` to the end of its flowfield, in turn.

    Returns the postures (F, D), the primitive of each frame, and the dead end (or None).
    """
    x = np.asarray(start, dtype=np.float64)
    postures, labels = [x], [controller[0] if controller else -1]
    for k, p in enumerate(controller):
        path, dead = flowfields[p].rollout(x, max_steps)
        postures.extend(path[1:])
        labels.extend([p] * (len(path) - 1))
        if dead:
            return np.array(postures), np.array(labels), {"step": k, "primitive": int(p), "frame": len(postures) - 1}
        x = path[-1]
    return np.array(postures), np.array(labels), None
