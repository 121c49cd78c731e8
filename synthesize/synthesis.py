"""Motion synthesis with a behaviour vocabulary (Jenkins 2003, 6.1; ALGORITHMS.md 2).

- :func:`concatenation_synthesis`: the first primitive by initial probabilities, one of its
  eagerly evaluated trajectories, then the next primitive by transition probabilities among
  those with a trajectory starting within ``validity`` of the current posture.
- :func:`forward_model_synthesis`: every frame the active primitive's flowfield predicts the
  next posture; at the end of its flowfield an arbitrator (a seeded random walk over the
  transition probabilities) picks the next primitive that can continue from there.

Both stop at a dead end and say where (frame, primitive, why), never extrapolating.
Postures are joint-angle feature vectors (see ``ingest.features``); turn the result into a
Motion with ``ingest.features_to_motion``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .errors import SynthesizeError


@dataclass
class SynthesisResult:
    """A synthesized posture sequence.

    Attributes
    ----------
    postures : ndarray (F, D)
    primitive : ndarray of int (F,)
        The active primitive of each frame.
    dead_end : dict or None
        ``{"frame", "primitive", "reason"}`` when synthesis stopped early.
    switches : list of (frame, primitive)
        Where each primitive began.
    jumps : list of (frame, distance)
        Forward synthesis: switches that jumped to the successor's nearest start.
    dead_ends : list of dict
        Every dead end met (with ``restart`` synthesis went on after each).
    """

    postures: np.ndarray
    primitive: np.ndarray
    dead_end: dict | None = None
    switches: list = field(default_factory=list)
    jumps: list = field(default_factory=list)
    dead_ends: list = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return len(self.postures)

    def jerk(self, frame_rate: float = 1.0) -> dict:
        """Statistics of the third difference of the postures (per second^3 at ``frame_rate``)."""
        if len(self.postures) < 4:
            return {"mean": 0.0, "p95": 0.0, "max": 0.0}
        j = np.linalg.norm(np.diff(self.postures, n=3, axis=0), axis=1) * frame_rate**3
        return {"mean": float(j.mean()), "p95": float(np.percentile(j, 95)), "max": float(j.max())}

    def transition_counts(self, n_primitives: int) -> np.ndarray:
        """Counts of primitive switches (a, b) in the order they happened."""
        counts = np.zeros((n_primitives, n_primitives), dtype=np.int64)
        seq = [p for _, p in self.switches]
        for a, b in zip(seq[:-1], seq[1:], strict=False):
            counts[a, b] += 1
        return counts


def _choose(rng: np.random.Generator, options: list[int], weights: np.ndarray) -> int | None:
    weights = np.asarray(weights, dtype=np.float64)
    if not options or weights.sum() <= 0:
        return None
    return options[int(rng.choice(len(options), p=weights / weights.sum()))]


def _successor(rng, flowfields, transitions, current: int, posture: np.ndarray, max_jump: float, at_end: bool,
               max_steps: int) -> tuple[int | None, np.ndarray | None, dict | None]:
    """The arbitrator: the next primitive (by transition probability among those whose
    flowfield covers ``posture``, or failing that whose nearest start lies within
    ``max_jump``), the start to jump to (or None), or a dead end with its reason."""
    prims = sorted(flowfields)
    successors = [b for b in prims if transitions[current, b] > 0]
    order = [b for b in successors if flowfields[b].in_support(posture)]
    near: dict[int, np.ndarray] = {}
    if not order and max_jump > 0:
        for b in successors:
            starts = flowfields[b].trajectories_[:, 0]
            d = np.linalg.norm(starts - posture, axis=1)
            if d.min() <= max_jump:
                near[b] = starts[int(np.argmin(d))]
        order = sorted(near)
    nxt = _choose(rng, order, np.array([transitions[current, b] for b in order]))
    if nxt is not None:
        return nxt, near.get(nxt), None
    why = "reached its end" if at_end else f"did not reach its end in {max_steps} steps"
    what = (f"no successor's flowfield covers the posture (successors {successors})" if successors else
            "it has no successor in the vocabulary (it only ended performances)")
    return None, None, {"frame": None, "primitive": int(current), "reason": f"primitive {current} {why}; {what}"}


def concatenation_synthesis(trajectories: Mapping[int, np.ndarray], initial: Mapping[int, float],
                            transitions: np.ndarray, n_frames: int, validity: float = 0.5, seed: int = 0
                            ) -> SynthesisResult:
    """Concatenate eagerly evaluated trajectories (seed 6.1).

    Parameters
    ----------
    trajectories : mapping of primitive -> ndarray (T, L, D)
        Each primitive's trajectories (exemplars and samples).
    initial : mapping of primitive -> probability
    transitions : ndarray (G, G)
        ``transitions[a, b]`` = P(b follows a).
    n_frames : int
    validity : float
        Transition-validity distance: the next trajectory must start this close to the
        current posture (joint-angle units).
    seed : int
    """
    rng = np.random.default_rng(seed)
    prims = sorted(trajectories)
    current = _choose(rng, prims, np.array([initial.get(p, 0.0) for p in prims]))
    if current is None:
        raise SynthesizeError("no primitive has a positive initial probability")
    traj = trajectories[current][rng.integers(len(trajectories[current]))]
    postures, labels, switches = [traj], [np.full(len(traj), current)], [(0, current)]
    total = len(traj)
    dead = None
    while total < n_frames:
        here = postures[-1][-1]
        options, weights, picks = [], [], []
        for b in prims:
            p = transitions[current, b] if current < len(transitions) and b < transitions.shape[1] else 0.0
            if p <= 0:
                continue
            starts = trajectories[b][:, 0]
            d = np.linalg.norm(starts - here, axis=1)
            valid = np.flatnonzero(d <= validity)
            if len(valid):
                options.append(b)
                weights.append(p)
                picks.append(valid)
        nxt = _choose(rng, options, np.array(weights))
        if nxt is None:
            dead = {"frame": int(total), "primitive": int(current),
                    "reason": f"no successor of primitive {current} starts within {validity:g} of the posture"}
            break
        valid = picks[options.index(nxt)]
        traj = trajectories[nxt][valid[rng.integers(len(valid))]][1:]  # its start repeats the current posture
        postures.append(traj)
        labels.append(np.full(len(traj), nxt))
        switches.append((int(total), int(nxt)))
        total += len(traj)
        current = nxt
    out = np.concatenate(postures)[:n_frames]
    return SynthesisResult(out, np.concatenate(labels)[:n_frames], dead, switches)


def forward_model_synthesis(flowfields: Mapping[int, object], initial: Mapping[int, float], transitions: np.ndarray,
                            n_frames: int, seed: int = 0, end_progress: float = 0.95, max_steps_per_primitive: int = 2000,
                            speed: str = "local", max_jump: float = 0.5, restart: bool = False) -> SynthesisResult:
    """Drive the flowfields frame by frame (seed 6.1, 5.2.4).

    Parameters
    ----------
    flowfields : mapping of primitive -> derive.vocabulary.Flowfield
    initial, transitions : as for :func:`concatenation_synthesis`
    n_frames : int
    seed : int
        Seeds the arbitrator's random walk and the start posture.
    end_progress : float
        A primitive has reached the end of its flowfield at this progress.
    max_steps_per_primitive : int
        A primitive that never reaches its end (a fixed point) is a dead end after this.
    speed : str
        ``previous``: every step as long as the previous one (the seed's rule); ``local``: as
        long as the nearby flowfield gradients (follows the primitive's own speed profile and
        drifts out of the support volume less).
    max_jump : float
        At a switch, a successor whose flowfield does not cover the posture may still be
        entered if one of its trajectory starts lies within ``max_jump`` (joint-angle units):
        synthesis jumps there, and the jump is recorded (it shows in the jerk). 0: never
        (the seed's rule: a dead end instead).
    restart : bool
        At a dead end, begin a new performance (a primitive by initial probabilities, one
        of its starts) instead of stopping, as a new take would; each restart is recorded
        in ``dead_ends`` and the result's ``dead_end`` is the first one.
    """
    rng = np.random.default_rng(seed)
    prims = sorted(flowfields)

    def begin() -> tuple[int, np.ndarray]:
        """A new performance: a primitive by initial probabilities, one of its starts."""
        first = _choose(rng, prims, np.array([initial.get(p, 0.0) for p in prims]))
        if first is None:
            raise SynthesizeError("no primitive has a positive initial probability")
        starts = flowfields[first].trajectories_[:, 0]
        return first, starts[rng.integers(len(starts))]

    current, x = begin()
    postures, labels, switches = [x], [current], [(0, current)]
    dead_ends: list[dict] = []

    def new_performance(event: dict) -> tuple[int, np.ndarray]:
        """Record a dead end and begin a new performance after it."""
        dead_ends.append(event)
        first, start = begin()
        switches.append((len(postures), int(first)))
        postures.append(start)
        labels.append(first)
        return first, start
    step = None
    steps_here = 0
    dead = None
    jumps: list[tuple[int, float]] = []
    while len(postures) < n_frames:
        ff = flowfields[current]
        pred = ff.predict(x, step)
        event = None
        if pred.dead_end:
            event = {"frame": len(postures), "primitive": int(current),
                     "reason": f"posture left primitive {current}'s support volume (distance {pred.distance:.3g} > "
                               f"{ff.support_radius_:.3g})"}
        else:
            steps_here += 1
            # A flowfield's last points have progress (L-2)/(L-1): never demand more than it has.
            at_end = pred.progress is not None and pred.progress >= min(end_progress, float(ff.progress_.max()) - 1e-9)
            if at_end or steps_here >= max_steps_per_primitive:
                nxt, target, event = _successor(rng, flowfields, transitions, current, pred.posture, max_jump,
                                                at_end, max_steps_per_primitive)
                if event is not None:  # the primitive's last posture stands before the dead end
                    event["frame"] = len(postures)
                    postures.append(pred.posture)
                    labels.append(current)
                else:
                    current, steps_here, step = nxt, 0, None  # the new primitive sets its own pace
                    switches.append((len(postures), int(nxt)))
                    if target is not None:
                        jumps.append((len(postures), float(np.linalg.norm(target - pred.posture))))
                        pred.posture = target
            elif speed == "previous":
                step = float(np.linalg.norm(pred.posture - x)) or step
        if event is not None:
            if not restart:
                dead_ends.append(event)
                dead = event
                break
            current, x = new_performance(event)
            steps_here, step = 0, None
            continue
        x = pred.posture
        postures.append(x)
        labels.append(current)
    out = SynthesisResult(np.array(postures)[:n_frames], np.array(labels)[:n_frames], dead, switches, jumps)
    out.dead_ends = dead_ends
    if dead is None and dead_ends:
        out.dead_end = None
    return out
