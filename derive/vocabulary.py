"""Primitive behaviours: eager evaluation and flowfield forward models (Jenkins 2003, 4.4, 5.3.5).

- :func:`shepard_interpolate` (inverse-distance weighting, exact at the exemplars) and
  :func:`rbf_interpolate` (scipy's radial basis functions) map exemplar-space points into
  the segment input space.
- :class:`EagerEvaluation` samples a primitive's exemplar space inside the hyperellipsoid of
  its exemplars' 3 major principal components (``n_samples`` points drawn uniformly in the
  unit ball, seeded) and interpolates each into a trajectory.
- :class:`Flowfield` is the forward model built from those trajectories: postures with
  their gradients; :meth:`Flowfield.predict` averages the gradients of the nearest
  flowfield points (cKDTree), distance-weighted, and steps by the previous step's length.
  Outside the support volume it returns no prediction (a dead end), never an extrapolation.
- :func:`out_of_sample` places new segments into an existing embedding (seed App. B style:
  Shepard interpolation from input space to embedding through the nearest exemplars).

Degenerate groups are handled, not crashed on: a group of one exemplar has no principal
axes, so its samples are that exemplar; a flat group (all exemplars equal, or spanning fewer
than 3 dimensions) samples only along the axes it has.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .errors import DeriveError


def shepard_interpolate(query: np.ndarray, points: np.ndarray, values: np.ndarray, power: float = 2.0) -> np.ndarray:
    """Shepard (inverse-distance-weighted) interpolation.

    Parameters
    ----------
    query : ndarray (Q, d)
    points : ndarray (E, d)
        Exemplar locations.
    values : ndarray (E, D)
        Values at the exemplars.
    power : float
        Distance exponent (2 is Shepard's).

    Returns
    -------
    ndarray (Q, D); exactly ``values[i]`` where a query coincides with ``points[i]``.
    """
    query = np.atleast_2d(np.asarray(query, dtype=np.float64))
    points = np.asarray(points, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if len(points) == 0:
        raise DeriveError("Shepard interpolation needs at least one exemplar")
    d = np.linalg.norm(query[:, None, :] - points[None, :, :], axis=2)
    exact = d < 1e-12
    with np.errstate(divide="ignore"):
        w = 1.0 / np.power(d, power)
    w[exact.any(axis=1)] = exact[exact.any(axis=1)].astype(float)
    w /= w.sum(axis=1, keepdims=True)
    return w @ values


def rbf_interpolate(query: np.ndarray, points: np.ndarray, values: np.ndarray, kernel: str = "thin_plate_spline"
                    ) -> np.ndarray:
    """Radial-basis interpolation (scipy ``RBFInterpolator``), the alternative to Shepard's.

    Falls back to Shepard's where the exemplars are too few or degenerate for the kernel.
    """
    from scipy.interpolate import RBFInterpolator

    points = np.asarray(points, dtype=np.float64)
    if len(points) < points.shape[1] + 2:
        return shepard_interpolate(query, points, values)
    try:
        return RBFInterpolator(points, values, kernel=kernel)(np.atleast_2d(query))
    except (np.linalg.LinAlgError, ValueError):
        return shepard_interpolate(query, points, values)


def unit_ball(n: int, dims: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniform in the ``dims``-dimensional unit ball."""
    direction = rng.normal(size=(n, dims))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    radius = rng.uniform(size=(n, 1)) ** (1.0 / max(dims, 1))
    return direction * radius


@dataclass
class EagerResult:
    """One primitive's eager evaluation.

    Attributes
    ----------
    samples : ndarray (n_samples, d)
        Sample points in exemplar (embedding) space.
    trajectories : ndarray (n_samples, length, D)
        Interpolated trajectories in joint-angle space.
    axes : ndarray (k, d)
        The principal axes used (k <= 3).
    radii : ndarray (k,)
        Half-extents of the sampling hyperellipsoid along those axes.
    """

    samples: np.ndarray
    trajectories: np.ndarray
    axes: np.ndarray
    radii: np.ndarray


class EagerEvaluation:
    """Eager evaluation of a primitive (seed 4.4).

    Parameters
    ----------
    n_samples : int
        N_sam, points drawn in the sampling space.
    n_axes : int
        Major principal components spanning the sampling space (seed: 3).
    coverage : float
        Half-extent of the hyperellipsoid along each axis, in standard deviations of the
        exemplars' projections (2 covers about 95% of a Gaussian group).
    method : str
        ``shepard`` or ``rbf``.
    power : float
        Shepard power.
    random_state : int
    """

    def __init__(self, n_samples: int = 30, n_axes: int = 3, coverage: float = 2.0, method: str = "shepard",
                 power: float = 2.0, random_state: int = 0):
        self.n_samples = n_samples
        self.n_axes = n_axes
        self.coverage = coverage
        self.method = method
        self.power = power
        self.random_state = random_state

    def evaluate(self, exemplar_coords: np.ndarray, exemplar_segments: np.ndarray, length: int) -> EagerResult:
        """Sample a primitive from its exemplars' embedding coordinates (E, d) and their
        time-normalized segments (E, length * D)."""
        Y = np.asarray(exemplar_coords, dtype=np.float64)
        X = np.asarray(exemplar_segments, dtype=np.float64)
        if len(Y) == 0:
            raise DeriveError("a primitive with no exemplars cannot be evaluated")
        if len(Y) != len(X):
            raise DeriveError("exemplar coordinates and segments differ in number")
        if self.method not in ("shepard", "rbf"):
            raise DeriveError(f"interpolation method must be shepard or rbf, got {self.method!r}")
        d = X.shape[1] // length
        rng = np.random.default_rng(self.random_state)
        mean = Y.mean(axis=0)
        if len(Y) == 1:
            axes, radii = np.zeros((0, Y.shape[1])), np.zeros(0)
        else:
            _, s, vt = np.linalg.svd(Y - mean, full_matrices=False)
            std = s / np.sqrt(len(Y) - 1)
            keep = [k for k in range(min(self.n_axes, len(std))) if std[k] > 1e-12 * max(std[0], 1e-300)]
            axes, radii = vt[keep], self.coverage * std[keep]
        if len(axes):
            ball = unit_ball(self.n_samples, len(axes), rng)
            samples = mean + (ball * radii) @ axes
        else:
            samples = np.repeat(mean[None], self.n_samples, axis=0)
        interp = shepard_interpolate(samples, Y, X, self.power) if self.method == "shepard" \
            else rbf_interpolate(samples, Y, X)
        return EagerResult(samples, interp.reshape(self.n_samples, length, d), axes, radii)


@dataclass
class Prediction:
    """A flowfield's answer: the next posture, or a dead end (``posture is None``)."""

    posture: np.ndarray | None
    progress: float | None
    distance: float

    @property
    def dead_end(self) -> bool:
        return self.posture is None


class Flowfield:
    """A primitive's forward model (seed 4.4, eq. 4.4; 5.3.5.1).

    Parameters
    ----------
    k : int
        Flowfield neighbours averaged per prediction.
    support_factor : float
        A posture farther than ``support_factor`` x the flowfield's typical point spacing
        (median nearest-neighbour distance between flowfield points, but at least the
        median step) from every flowfield point is outside the support volume.
    condition_quantile : float
        Pre/post-condition regions: the start (end) postures of the trajectories, with a
        radius covering this quantile of their distances to their centroid.

    Attributes (after :meth:`fit`)
    ----------
    points_ : ndarray (P, D)
    gradients_ : ndarray (P, D)
    progress_ : ndarray (P,)
        0 at a trajectory's start, 1 at its end.
    support_radius_ : float
    precondition_ : (centre (D,), radius)
    postcondition_ : (centre (D,), radius)
    """

    def __init__(self, k: int = 8, support_factor: float = 3.0, condition_quantile: float = 0.9):
        self.k = k
        self.support_factor = support_factor
        self.condition_quantile = condition_quantile

    def fit(self, trajectories: np.ndarray) -> Flowfield:
        """Build from trajectories (T, length, D): exemplars and eager samples alike."""
        traj = np.asarray(trajectories, dtype=np.float64)
        if traj.ndim != 3 or traj.shape[1] < 2 or len(traj) == 0:
            raise DeriveError(f"flowfield needs trajectories (T, length >= 2, D), got shape {traj.shape}")
        if not np.isfinite(traj).all():
            raise DeriveError("flowfield trajectories contain NaN or infinity")
        t, length, _ = traj.shape
        self.points_ = traj[:, :-1].reshape(-1, traj.shape[2])
        self.gradients_ = np.diff(traj, axis=1).reshape(-1, traj.shape[2])
        self.progress_ = np.tile(np.arange(length - 1) / (length - 1), t)
        self.tree_ = cKDTree(self.points_)
        spacing = self.tree_.query(self.points_, k=2)[0][:, 1] if len(self.points_) > 1 else np.zeros(1)
        steps = np.linalg.norm(self.gradients_, axis=1)
        scale = max(float(np.median(spacing)), float(np.median(steps)), 1e-9)
        self.support_radius_ = self.support_factor * scale
        self.mean_step_ = float(np.mean(steps))
        self.precondition_ = self._region(traj[:, 0])
        self.postcondition_ = self._region(traj[:, -1])
        self.trajectories_ = traj
        return self

    def _region(self, postures: np.ndarray) -> tuple[np.ndarray, float]:
        centre = postures.mean(axis=0)
        d = np.linalg.norm(postures - centre, axis=1)
        radius = float(np.quantile(d, self.condition_quantile)) if len(d) > 1 else 0.0
        return centre, max(radius, self.support_radius_)

    def in_support(self, posture: np.ndarray) -> bool:
        """Whether a posture lies inside the flowfield's support volume."""
        d, _ = self.tree_.query(np.asarray(posture, dtype=np.float64), k=1)
        return bool(d <= self.support_radius_)

    def progress(self, posture: np.ndarray) -> float | None:
        """How far through the primitive a posture is (0 start, 1 end), or None outside support."""
        d, i = self.tree_.query(np.asarray(posture, dtype=np.float64), k=min(self.k, len(self.points_)))
        d, i = np.atleast_1d(d), np.atleast_1d(i)
        if d[0] > self.support_radius_:
            return None
        w = 1.0 / np.maximum(d, 1e-12)
        return float(np.sum(w * self.progress_[i]) / np.sum(w))

    def predict(self, posture: np.ndarray, step_length: float | None = None) -> Prediction:
        """The next posture from ``posture`` (D,).

        ``step_length`` is the magnitude of the previous step (seed: the difference of the two
        previous states); None uses the neighbours' mean gradient length.
        """
        x = np.asarray(posture, dtype=np.float64)
        d, i = self.tree_.query(x, k=min(self.k, len(self.points_)))
        d, i = np.atleast_1d(d), np.atleast_1d(i)
        if d[0] > self.support_radius_:
            return Prediction(None, None, float(d[0]))
        w = 1.0 / np.maximum(d, 1e-12)
        g = np.sum(w[:, None] * self.gradients_[i], axis=0) / np.sum(w)
        norm = np.linalg.norm(g)
        if norm < 1e-15:
            return Prediction(x.copy(), float(np.sum(w * self.progress_[i]) / np.sum(w)), float(d[0]))
        length = step_length if step_length is not None else float(np.mean(np.linalg.norm(self.gradients_[i], axis=1)))
        nxt = x + g / norm * length
        return Prediction(nxt, float(np.sum(w * self.progress_[i]) / np.sum(w)), float(d[0]))

    def rollout(self, start: np.ndarray, max_steps: int, step_length: float | None = None,
                keep_speed: bool = False) -> tuple[np.ndarray, bool]:
        """Follow the flowfield from ``start`` until it reaches its end, a dead end, or
        ``max_steps``.

        With ``keep_speed`` every step has the previous step's length (the seed's rule,
        starting from ``step_length``); otherwise each step takes the local gradients'
        length, which follows the primitive's own speed profile.

        Returns the postures (S, D) and whether it stopped at a dead end.
        """
        path = [np.asarray(start, dtype=np.float64)]
        prev = step_length
        last = (self.trajectories_.shape[1] - 2) / (self.trajectories_.shape[1] - 1)
        for _ in range(max_steps):
            p = self.predict(path[-1], prev if keep_speed else None)
            if p.dead_end:
                return np.array(path), True
            prev = float(np.linalg.norm(p.posture - path[-1])) or prev
            path.append(p.posture)
            if p.progress is not None and p.progress >= last - 1e-9:
                break
        return np.array(path), False


def out_of_sample(new_segments: np.ndarray, segments: np.ndarray, embedding: np.ndarray, k: int = 5,
                  power: float = 2.0) -> np.ndarray:
    """Embed new segments (M, l*D) into an existing embedding by Shepard interpolation of
    the embedding coordinates of their ``k`` nearest training segments."""
    tree = cKDTree(np.asarray(segments, dtype=np.float64))
    d, idx = tree.query(np.asarray(new_segments, dtype=np.float64), k=min(k, len(segments)))
    d, idx = np.atleast_2d(d), np.atleast_2d(idx)
    return np.array([_idw(d[r], embedding[idx[r]], power) for r in range(len(idx))])


def _idw(distances: np.ndarray, values: np.ndarray, power: float) -> np.ndarray:
    if distances[0] < 1e-12:
        return values[0]
    w = 1.0 / np.power(distances, power)
    return (w[:, None] * values).sum(axis=0) / w.sum()


@dataclass
class VocabularyParams:
    """Parameters of :func:`derive_vocabulary`.

    Attributes
    ----------
    n_samples : int
        N_sam per primitive (eager evaluation).
    n_axes : int
        Principal axes of the sampling space (seed: 3).
    coverage : float
        Sampling hyperellipsoid half-extent, in standard deviations.
    method : str
        ``shepard`` or ``rbf``.
    power : float
        Shepard power.
    k : int
        Flowfield neighbours per prediction.
    support_factor : float
        Support-volume radius in units of the flowfield's point spacing.
    store_stride : int
        Keep every n-th flowfield point in the stored table (all are used in memory).
    random_state : int
    """

    n_samples: int = 30
    n_axes: int = 3
    coverage: float = 2.0
    method: str = "shepard"
    power: float = 2.0
    k: int = 8
    support_factor: float = 3.0
    store_stride: int = 2
    random_state: int = 0


@dataclass
class Vocabulary:
    """A derived vocabulary in memory: tables (pyarrow) and the flowfield models (``models``,
    ``samples``: by primitive, for all or for those :func:`derive_vocabulary` was asked to keep)."""

    primitives: object
    exemplars: object
    transitions: object
    meta_levels: object
    flowfields: object
    models: dict
    samples: dict


def _transition_rows(labels, clips, members, level, behavior):
    """Transition counts among ``members`` (consecutive segments of one clip, both members),
    row-normalized: a meta-level behaviour's own transition model."""
    idx = np.flatnonzero(np.isin(labels, members))
    rows = []
    counts: dict[tuple[int, int], int] = {}
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        if b == a + 1 and clips[a] == clips[b]:
            counts[(int(labels[a]), int(labels[b]))] = counts.get((int(labels[a]), int(labels[b])), 0) + 1
    totals: dict[int, int] = {}
    for (a, _), c in counts.items():
        totals[a] = totals.get(a, 0) + c
    for (a, b), c in sorted(counts.items()):
        rows.append(dict(level=level, behavior=behavior, from_primitive=a, to_primitive=b, count=c,
                         probability=c / totals[a]))
    return rows


def derive_vocabulary(X: np.ndarray, Y: np.ndarray, clips: np.ndarray, starts, ends, levels: list[np.ndarray],
                      length: int, params: VocabularyParams | None = None,
                      keep_models: int | None = None) -> Vocabulary:
    """Primitives (eager evaluation + flowfields) and meta-level behaviours from grouped segments.

    Parameters
    ----------
    X : ndarray (N, length * D)
        Time-normalized segments.
    Y : ndarray (N, d)
        Their embedding.
    clips, starts, ends : per-segment clip and frame interval
    levels : list of ndarray (N,)
        Group labels: primitives first, then each meta level.
    length : int
    params : VocabularyParams
    keep_models : int, optional
        Keep the flowfield models and samples in memory (``models``, ``samples``) only for
        this many primitives, those with the most exemplars (ties to the lower index); None
        keeps every one. The tables hold every primitive either way. A model holds its
        trajectories, their steps and a tree of them, several MB at 57 DOF: thousands of
        primitives kept would take more memory than a machine has.
    """
    import pyarrow as pa

    params = params or VocabularyParams()
    labels = np.asarray(levels[0])
    clips = np.asarray(clips)
    n_prim = int(labels.max() + 1) if len(labels) else 0
    sizes = np.bincount(labels, minlength=n_prim) if len(labels) else np.zeros(0, dtype=int)
    kept = set(range(n_prim)) if keep_models is None else set(
        np.argsort(-sizes, kind="stable")[:max(0, keep_models)].tolist())
    D = X.shape[1] // length
    prim_rows, ex_rows, flow_rows = [], [], []
    models, samples = {}, {}
    for p in range(n_prim):
        members = np.flatnonzero(labels == p)
        if len(members) == 0:
            continue  # an empty group: nothing to evaluate
        ev = EagerEvaluation(params.n_samples, params.n_axes, params.coverage, params.method, params.power,
                             params.random_state + p).evaluate(Y[members], X[members], length)
        exemplar_traj = X[members].reshape(len(members), length, D)
        ff = Flowfield(params.k, params.support_factor).fit(np.concatenate([exemplar_traj, ev.trajectories]))
        if p in kept:
            models[p] = ff
            samples[p] = ev
        durations = np.asarray(ends)[members] - np.asarray(starts)[members]
        prim_rows.append(dict(
            primitive=p, exemplars=int(len(members)), mean_frames=float(durations.mean()),
            initial_probability=float(len(members) / len(labels)), sampling_axes=int(len(ev.axes)),
            support_radius=float(ff.support_radius_), flow_points=int(len(ff.points_)),
            **{f"level{k + 2}": int(np.asarray(lv)[members[0]]) for k, lv in enumerate(levels[1:])}))
        for m in members:
            ex_rows.append(dict(primitive=p, segment=int(m), clip=str(clips[m]), start=int(starts[m]), end=int(ends[m]),
                                **{f"y{k}": float(Y[m, k]) for k in range(min(3, Y.shape[1]))}))
        flow_rows.append(_flowfield_columns(p, np.concatenate([exemplar_traj, ev.trajectories]), len(members),
                                            length, params.store_stride))
    trans_rows = _transition_rows(labels, clips, np.arange(n_prim), 1, -1)
    meta_rows = []
    for k, lv in enumerate(levels[1:], start=2):
        lv = np.asarray(lv)
        for b in np.unique(lv):
            member_prims = np.unique(labels[lv == b])
            pops = np.array([np.sum(labels == q) for q in member_prims], dtype=float)
            for q, pop in zip(member_prims, pops, strict=True):
                meta_rows.append(dict(level=k, behavior=int(b), primitive=int(q), initial_probability=float(pop / pops.sum())))
            trans_rows += _transition_rows(labels, clips, member_prims, k, int(b))
    empty_trans = {"level": [], "behavior": [], "from_primitive": [], "to_primitive": [], "count": [], "probability": []}
    return Vocabulary(
        primitives=pa.Table.from_pylist(prim_rows),
        exemplars=pa.Table.from_pylist(ex_rows),
        transitions=pa.Table.from_pylist(trans_rows) if trans_rows else pa.table(empty_trans),
        meta_levels=pa.Table.from_pylist(meta_rows) if meta_rows else pa.table(
            {"level": [], "behavior": [], "primitive": [], "initial_probability": []}),
        flowfields=_flowfield_table(flow_rows, D),
        models=models, samples=samples)


def _flowfield_columns(primitive: int, trajectories: np.ndarray, n_exemplars: int, length: int, stride: int
                       ) -> dict:
    """One primitive's stored flowfield rows as columns: every ``stride``-th step of each
    trajectory (T, length, D), its posture and its gradient (the next posture minus it)."""
    steps = np.arange(0, length - 1, max(1, stride))
    n_traj = len(trajectories)
    return {"primitive": np.full(n_traj * len(steps), primitive), "trajectory": np.repeat(np.arange(n_traj), len(steps)),
            "kind": np.repeat(np.where(np.arange(n_traj) < n_exemplars, "exemplar", "sample"), len(steps)),
            "step": np.tile(steps, n_traj), "progress": np.tile(steps / (length - 1), n_traj),
            "posture": trajectories[:, steps].reshape(-1, trajectories.shape[2]),
            "gradient": (trajectories[:, steps + 1] - trajectories[:, steps]).reshape(-1, trajectories.shape[2])}


def _flowfield_table(parts: list[dict], dofs: int):
    """The ``flowfields`` table of every primitive's columns; posture and gradient are
    list<double> columns of ``dofs`` values."""
    import pyarrow as pa

    def joined(key):
        return np.concatenate([c[key] for c in parts]) if parts else np.zeros(0)

    def vectors(key):
        values = np.concatenate([c[key] for c in parts]) if parts else np.zeros((0, dofs))
        offsets = np.arange(0, (len(values) + 1) * dofs, dofs, dtype=np.int32)
        return pa.ListArray.from_arrays(pa.array(offsets), pa.array(values.ravel(), type=pa.float64()))

    return pa.table({"primitive": pa.array(joined("primitive"), pa.int64()),
                     "trajectory": pa.array(joined("trajectory"), pa.int64()),
                     "kind": pa.array(joined("kind").astype(str).tolist() if parts else [], pa.string()),
                     "step": pa.array(joined("step"), pa.int64()),
                     "progress": pa.array(joined("progress"), pa.float64()),
                     "posture": vectors("posture"), "gradient": vectors("gradient")})


def trajectories_from_table(flowfields) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Per primitive, the stored trajectories (T, steps, D) and their kinds, from a
    ``flowfields`` table (primitive, trajectory, kind, step, posture)."""
    prim = np.asarray(flowfields.column("primitive").to_pylist())
    traj = np.asarray(flowfields.column("trajectory").to_pylist())
    step = np.asarray(flowfields.column("step").to_pylist())
    kinds = flowfields.column("kind").to_pylist()
    postures = np.asarray(flowfields.column("posture").to_pylist(), dtype=np.float64)
    out = {}
    for p in np.unique(prim):
        rows = np.flatnonzero(prim == p)
        order = rows[np.lexsort((step[rows], traj[rows]))]
        ids = np.unique(traj[rows])
        per = len(order) // len(ids)
        kind_of = {int(traj[r]): kinds[r] for r in rows}
        out[int(p)] = (postures[order].reshape(len(ids), per, -1), np.array([kind_of[int(t)] for t in ids]))
    return out


def _mean_trajectories(flowfields) -> dict:
    return {p: traj.mean(axis=0) for p, (traj, _) in trajectories_from_table(flowfields).items()}


def compare_vocabularies(flowfields, transitions, derived_flowfields, derived_transitions,
                         match_distance: float | None = None) -> dict:
    """The feedback property (seed 5.2.5): how far a vocabulary derived from motion the first
    one synthesized resembles it.

    Parameters
    ----------
    flowfields, transitions : pyarrow.Table
        The original vocabulary's ``flowfields`` and ``transitions`` tables.
    derived_flowfields, derived_transitions : pyarrow.Table
        The derived vocabulary's.
    match_distance : float or None
        A derived primitive matches the original primitive whose mean trajectory is nearest
        when closer than this (radians, RMS over samples and DOF); None: the original's
        median nearest-neighbour distance between its own primitives.

    Returns
    -------
    dict
        Primitive counts, matched primitives, originals covered, the distance used, and how
        many derived level-1 transitions map onto original ones.
    """
    orig = _mean_trajectories(flowfields)
    new = _mean_trajectories(derived_flowfields)
    steps = min(min(t.shape[0] for t in orig.values()), min(t.shape[0] for t in new.values()))

    def resample(t):
        idx = np.linspace(0, len(t) - 1, steps)
        return np.stack([np.interp(idx, np.arange(len(t)), t[:, d]) for d in range(t.shape[1])], axis=1)

    o_keys, n_keys = sorted(orig), sorted(new)
    original = np.stack([resample(orig[k]) for k in o_keys])
    derived = np.stack([resample(new[k]) for k in n_keys])
    dist = np.sqrt(((derived[:, None] - original[None]) ** 2).mean(axis=(2, 3)))  # (derived, original) RMS
    if match_distance is None:
        own = np.sqrt(((original[:, None] - original[None]) ** 2).mean(axis=(2, 3)))
        np.fill_diagonal(own, np.inf)
        threshold = float(np.median(own.min(axis=1))) if len(original) > 1 else float("inf")
    else:
        threshold = float(match_distance)
    nearest = dist.argmin(axis=1)
    matched = dist.min(axis=1) <= threshold
    mapping = {n_keys[i]: o_keys[nearest[i]] for i in range(len(n_keys)) if matched[i]}
    orig_edges = {(r["from_primitive"], r["to_primitive"]) for r in transitions.to_pylist() if r["level"] == 1}
    new_edges = [(r["from_primitive"], r["to_primitive"]) for r in derived_transitions.to_pylist() if r["level"] == 1]
    mapped = [(mapping[a], mapping[b]) for a, b in new_edges if a in mapping and b in mapping]
    kept = sum(1 for e in mapped if e in orig_edges)
    return {
        "original_primitives": len(o_keys), "derived_primitives": len(n_keys),
        "matched_primitives": int(matched.sum()), "original_primitives_covered": len(set(mapping.values())),
        "match_distance": threshold, "median_nearest_distance": float(np.median(dist.min(axis=1))),
        "derived_transitions": len(new_edges), "mappable_transitions": len(mapped),
        "transitions_in_original": kept,
    }
