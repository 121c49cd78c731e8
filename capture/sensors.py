"""Relative localization of body-worn sensors from their pairwise proximity readings (seed A.2).

Motes on a body read each other's signal strength, which falls with distance; turned into
distances the readings are asymmetric (each mote transmits and receives with its own gain),
noisy, missing where a pair did not hear each other, and blind beyond a range. From one
frame's N x N readings the sensors are placed in a common frame, up to a rigid motion and a
reflection, as the seed's appendix A.2 does:

- pairs are arbitrated into symmetry by the smaller reading, ``D_s = min(D, D^T)``
  (a bad radio reads farther, not nearer);
- a pair is *symmetric* where its two readings agree within ``d_eps``; a mote symmetric with
  at least ``n_symmetric`` others (the seed: half of the others) is *significantly
  symmetric*, and those motes are the landmarks of Isomap: the embedding leans on the pairs
  whose readings are trustworthy;
- Isomap: the ``n_neighbors`` nearest of each mote by ``D_s`` form a graph (``N - 1``: every
  pair read, its reading kept as it is), shortest paths from the landmarks, and Landmark
  MDS (:func:`pdbv.derive.isomap.landmark_mds`; the same code the vocabulary's embeddings
  use) in ``n_components`` dimensions.

Beyond the seed (each can be turned off in :class:`SensorLocalizationParams`):

- a pair never read is imputed from the placement;
- the placement is fitted to the readings as distances by Levenberg-Marquardt
  (:func:`refine_distances`);
- in a sequence, each mote's gains are first calibrated over the take
  (:func:`calibrate_sensors`). The difference of its transmit and receive gains comes from
  its readings' ratios (:func:`calibrate_gains`). Their sum scales both readings of a pair
  alike; it is fitted jointly with the geometry of frames spread over the take
  (:func:`fit_gain_sums`). Calibrated readings are trusted alike: every mote is a landmark,
  and a pair's two readings are averaged.

A sequence of frames is localized frame by frame, each aligned to the one before by an
orthogonal Procrustes fit (rotation or reflection, and translation; no scale, the readings
are metric), so that every sensor comes out as one consistent track. A take localized in
pieces is joined the same way (:func:`join_pieces`). Where the motes name body joints, the
tracks are stood upright, a mirror image undone (:func:`upright_tracks`), and made a motion
(:func:`motion_from_sensor_tracks`).

Pure compute over arrays: readings (T, N, N) in metres with NaN where missing, positions
(T, N, d) out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import CaptureError


@dataclass
class SensorLocalizationParams:
    """How one frame of pairwise readings is localized (seed A.2).

    Attributes
    ----------
    n_neighbors : int or None
        Nearest motes each links to in the Isomap graph; None: every other mote (``N - 1``,
        the seed's Euclidean case). Seed: 3 or N - 1.
    n_components : int
        Dimensions of the localization (2 for the seed's planar hexagon, 3 on a body).
    d_eps : float
        Two readings of a pair within this many metres of each other make it symmetric. The
        seed: 15 signal-strength units, on readings of 69-196 (about a tenth of their
        range); here 0.15 m, a tenth of a body's span.
    n_symmetric : int or None
        Symmetric pairs a mote needs to be a landmark; None: ``ceil((N - 1) / 2)`` (seed).
    average_symmetric : bool or None
        A symmetric pair's two readings averaged instead of the smaller kept (the seed keeps
        the smaller for every pair). None: averaged where the readings were calibrated
        (:func:`localize_sequence`), whose two readings of a pair then differ by noise only
        and whose smaller is biased short by it; the seed's smaller elsewhere.
    impute_iterations : int
        Times a pair never read is given the distance the localization puts between its
        motes and the landmarks are placed again (0: its shortest path through the others).
    refine_iterations : int
        Levenberg-Marquardt iterations fitting the positions to the pairs read
        (:func:`refine_distances`), from the Landmark-MDS solution (0: the seed's MDS as it is).
    calibrate_gains : bool
        In a sequence (:func:`localize_sequence`), first correct every reading for its two
        motes' gains, estimated over the whole take (:func:`calibrate_sensors`); not in the
        seed, which arbitrates each pair alone.
    calibrate_scales : bool
        With ``calibrate_gains``, estimate each mote's gain sum (transmit plus receive, which
        scales both readings of its pairs alike) jointly with the positions of
        ``calibration_frames`` frames, besides the gain difference its readings' ratios show.
    calibration_frames : int
        Frames, spread evenly over the take, the gain sums are fitted on.
    """

    n_neighbors: int | None = None
    n_components: int = 3
    d_eps: float = 0.15
    n_symmetric: int | None = None
    average_symmetric: bool | None = None
    impute_iterations: int = 10
    refine_iterations: int = 5
    calibrate_gains: bool = True
    calibrate_scales: bool = True
    calibration_frames: int = 40


def _check_readings(D: np.ndarray, what: str = "readings") -> np.ndarray:
    D = np.asarray(D, dtype=np.float64)
    if D.ndim != 2 or D.shape[0] != D.shape[1]:
        raise CaptureError(f"{what}: expected a square N x N matrix, got shape {D.shape}")
    if D.shape[0] < 3:
        raise CaptureError(f"{what}: {D.shape[0]} sensors; localization needs at least 3")
    off = D[~np.eye(len(D), dtype=bool)]
    if np.isinf(off).any():
        raise CaptureError(f"{what}: infinite reading (use NaN for a pair that was not heard)")
    if (off[~np.isnan(off)] < 0).any():
        raise CaptureError(f"{what}: negative distance reading")
    return D


def symmetrize(D: np.ndarray, d_eps: float, average_symmetric: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``D_s = min(D, D^T)`` (NaN only where neither direction was heard) and which pairs are
    symmetric (both heard, ``|D_ij - D_ji| < d_eps``).

    Returns
    -------
    D_s : ndarray, shape (N, N)
        Zero diagonal.
    symmetric : ndarray of bool, shape (N, N)
        False on the diagonal.
    """
    D = _check_readings(D)
    Ds = np.fmin(D, D.T)
    with np.errstate(invalid="ignore"):
        symmetric = np.abs(D - D.T) < d_eps
    symmetric &= ~np.isnan(D) & ~np.isnan(D.T)
    np.fill_diagonal(symmetric, False)
    if average_symmetric:
        Ds = np.where(symmetric, 0.5 * (D + D.T), Ds)
    np.fill_diagonal(Ds, 0.0)
    return Ds, symmetric


def significant_motes(symmetric: np.ndarray, n_symmetric: int | None = None) -> np.ndarray:
    """Indices of the motes symmetric with at least ``n_symmetric`` others (default
    ``ceil((N - 1) / 2)``, the seed's)."""
    n = len(symmetric)
    need = math.ceil((n - 1) / 2) if n_symmetric is None else int(n_symmetric)
    return np.flatnonzero(np.asarray(symmetric).sum(axis=1) >= need)


def localize(D: np.ndarray, params: SensorLocalizationParams | None = None,
             calibrated: bool = False, also_from: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Place the N sensors of one frame of readings in ``params.n_components`` dimensions.

    Parameters
    ----------
    D : ndarray, shape (N, N)
        ``D[i, j]``: the distance, in metres, that mote j's reception of mote i reads as;
        NaN where j did not hear i. The diagonal is ignored.
    params : SensorLocalizationParams
    calibrated : bool
        The readings' gains were taken out (:meth:`SensorCalibration.apply`): each reading
        is then as good as any other, so every mote is a landmark, every pair read is
        fitted, and (with ``average_symmetric`` None) a pair's two readings are averaged.
        Otherwise the seed's arbitration decides which motes and pairs are trusted.
    also_from : ndarray, shape (N, n_components), optional
        Another placement to fit from (the frame before's, in a take): where the readings
        leave the placement loose, the fit from Landmark MDS and the fit from here can land
        apart, and the one that fits the readings better is kept.

    Returns
    -------
    Y : ndarray, shape (N, n_components)
        Positions, metres, up to a rigid motion and a reflection.
    info : dict
        ``landmarks`` (indices used as Isomap landmarks: the significantly symmetric motes,
        or every mote where fewer than ``n_components + 1`` are), ``symmetric_pairs``,
        ``linked_edges`` (pairs added to join a graph in pieces).
    """
    from scipy.sparse.csgraph import dijkstra

    from pdbv.derive.isomap import (
        knn_from_distances,
        landmark_mds,
        link_components,
        symmetric_graph,
    )

    params = params or SensorLocalizationParams()
    average = calibrated if params.average_symmetric is None else params.average_symmetric
    Ds, symmetric = symmetrize(D, params.d_eps, average)
    n = len(Ds)
    if params.n_components < 1 or params.n_components >= n:
        raise CaptureError(f"n_components={params.n_components}: between 1 and {n - 1} for {n} sensors")
    landmarks = np.arange(n) if calibrated else significant_motes(symmetric, params.n_symmetric)
    if len(landmarks) < params.n_components + 1:
        # Too few trustworthy motes to span the space: every mote is a landmark.
        landmarks = np.arange(n)
    missing = np.isnan(Ds)
    k = n - 1 if params.n_neighbors is None else min(int(params.n_neighbors), n - 1)
    if k < 1:
        raise CaptureError(f"n_neighbors={params.n_neighbors}: at least 1")

    def shortest_paths() -> tuple[np.ndarray, int]:
        idx, dist = knn_from_distances(np.where(missing, np.inf, Ds), k)
        heard = np.isfinite(dist)
        rows = np.repeat(np.arange(n), k)[heard.ravel()]
        graph = symmetric_graph(n, rows, idx.ravel()[heard.ravel()], dist.ravel()[heard.ravel()])
        # Pieces the readings do not join are linked by their nearest pair that was read; a
        # pair never read in either direction cannot link anything, so it is given the
        # largest reading.
        fill = np.where(missing, np.nanmax(Ds) * 2 if np.isfinite(np.nanmax(Ds)) else 1.0, Ds)
        graph, _, linked = link_components(graph, D=fill)
        return dijkstra(graph, directed=False, indices=landmarks), linked

    linked = 0
    if params.n_neighbors is None:
        # Every pair is a neighbour (the seed's K = N - 1): a pair read keeps its reading, for a
        # shortest path over noisy readings cuts corners (two readings a little short sum to
        # less than one). A pair never read starts from the triangle inequality's lower bound,
        # max_k |D_ik - D_kj|, which a body's many sensors make tight, where its path through
        # the others is its upper bound, loose wherever no sensor lies between the two (on 20
        # scattered sensors, 0.72 m for a pair 0.35 m apart); its shortest path only where no
        # sensor was read by both (so the graph is built only then).
        spread = np.abs(Ds[landmarks][:, None, :] - Ds[None, :, :])  # (M, N, N): |D_ik - D_jk|
        lower = np.max(np.where(np.isnan(spread), -np.inf, spread), axis=2)
        start = lower
        if not np.isfinite(lower[missing[landmarks]]).all():
            paths, linked = shortest_paths()
            start = np.where(np.isfinite(lower), lower, paths)
        geodesic = np.where(missing[landmarks], start, Ds[landmarks])
    else:
        geodesic, linked = shortest_paths()
    Y, _ = landmark_mds(geodesic, landmarks, params.n_components)
    read = ~missing[landmarks]

    def stress(Z: np.ndarray) -> float:
        placed = np.linalg.norm(Z[landmarks][:, None] - Z[None], axis=-1)
        return float(np.mean((placed - geodesic)[read] ** 2))

    best = stress(Y)
    for _ in range(params.impute_iterations if missing.any() else 0):
        # A pair never read is given the distance the localization puts between its two
        # motes, and the landmarks are placed again (MDS with missing data by imputation),
        # for as long as that fits the pairs read better.
        placed = np.linalg.norm(Y[landmarks][:, None] - Y[None], axis=-1)
        again, _ = landmark_mds(np.where(read, geodesic, placed), landmarks, params.n_components)
        score = stress(again) if np.isfinite(again).all() else np.inf
        if not score < best:
            break
        Y, best = again, score
    if params.refine_iterations > 0:
        # The pairs Landmark MDS trusted: read, with a landmark at one end at least (two bad
        # radios' readings of each other are both long, and their minimum too).
        is_landmark = np.zeros(n, dtype=bool)
        is_landmark[landmarks] = True
        trusted = ~missing & (is_landmark[:, None] | is_landmark[None, :] | calibrated)
        Y = refine_distances(Y, Ds, trusted, params.refine_iterations)
        if also_from is not None:
            other = refine_distances(np.asarray(also_from, dtype=np.float64), Ds, trusted, params.refine_iterations)
            if _stress(other, Ds, trusted) < _stress(Y, Ds, trusted):
                Y = other
    return Y, {"landmarks": landmarks, "symmetric_pairs": int(symmetric.sum() // 2), "linked_edges": linked}


def _stress(Y: np.ndarray, D: np.ndarray, pairs: np.ndarray) -> float:
    """The sum of squares, over the ``pairs``, of each placed distance less its reading."""
    placed = np.linalg.norm(Y[:, None] - Y[None], axis=-1)
    return float(np.sum(((placed - D) ** 2)[pairs]))


def refine_distances(Y: np.ndarray, D: np.ndarray, pairs: np.ndarray, iterations: int) -> np.ndarray:
    """``Y`` (N, d) moved to fit the distances ``D`` (N, N, metres) of the ``pairs`` (N, N
    bool, symmetric) in the least-squares sense, by Levenberg-Marquardt.

    The MDS solution fits the doubly centred squares of the distances, which noise on the
    short pairs bends; this fits each reading as a distance (the stress of metric MDS).
    Damped Gauss-Newton steps reach its minimum in a few iterations where the Guttman
    transform of SMACOF creeps: on calibrated readings of 20 motes on a body, from the same
    start over the same pairs, 5 of these fit as well as 100 of SMACOF's (1.87 cm; 2.42
    against 2.44 with 30% of the readings lost) in a fifth of the time of 30.

    Returns
    -------
    ndarray, shape (N, d)
    """
    X = np.asarray(Y, dtype=np.float64).copy()
    n, d = X.shape
    W = np.asarray(pairs, dtype=bool) & ~np.eye(n, dtype=bool)
    W = W & W.T
    target = np.where(W, D, 0.0)

    def residuals(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        diff = Z[:, None, :] - Z[None, :, :]
        dist = np.linalg.norm(diff, axis=-1)
        return diff, dist, np.where(W, dist - target, 0.0)

    diff, dist, r = residuals(X)
    cost = float((r ** 2).sum())
    damping = 1e-3
    for _ in range(iterations):
        g = np.where(W[..., None], diff / np.maximum(dist, 1e-12)[..., None], 0.0)  # d dist_ij / d x_i
        outer = g[..., :, None] * g[..., None, :]  # (N, N, d, d)
        H = -outer
        H[np.arange(n), np.arange(n)] = outer.sum(axis=1)
        H = H.transpose(0, 2, 1, 3).reshape(n * d, n * d)
        grad = (g * r[..., None]).sum(axis=1).ravel() * 2.0  # each pair appears twice in r
        scale = np.diag(H).copy() + 1e-12
        while True:
            # H is singular along the rigid motions; the damping makes every step unique.
            step = np.linalg.solve(H + damping * np.diag(scale), -0.5 * grad)
            trial = X + step.reshape(n, d)
            t_diff, t_dist, t_r = residuals(trial)
            t_cost = float((t_r ** 2).sum())
            if t_cost < cost:
                # Converged when a step no longer gains a millionth of the cost.
                done = cost - t_cost <= 1e-6 * cost
                X, diff, dist, r, cost = trial, t_diff, t_dist, t_r, t_cost
                damping = max(damping / 10.0, 1e-9)
                break
            damping *= 10.0
            if damping > 1e4:
                return X
        if done:
            break
    return X


def _similarity_fit(Y: np.ndarray, reference: np.ndarray, scale: bool) -> tuple[np.ndarray, float, np.ndarray,
                                                                                  np.ndarray]:
    """``(R, s, mu_y, mu_r)`` of the least-squares ``s (Y - mu_y) R + mu_r`` onto ``reference``;
    ``R`` orthogonal (a rotation or a reflection: MDS gives positions only up to one)."""
    Y = np.asarray(Y, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    if Y.shape != reference.shape:
        raise CaptureError(f"procrustes: shapes {Y.shape} and {reference.shape} differ")
    mu_y, mu_r = Y.mean(axis=0), reference.mean(axis=0)
    A, B = Y - mu_y, reference - mu_r
    U, S, Vt = np.linalg.svd(A.T @ B)
    s = float(S.sum() / max((A ** 2).sum(), 1e-300)) if scale else 1.0
    return U @ Vt, s, mu_y, mu_r


def procrustes(Y: np.ndarray, reference: np.ndarray, scale: bool = False) -> tuple[np.ndarray, float]:
    """``Y`` (N, d) moved onto ``reference`` (N, d) by the least-squares rotation or
    reflection and translation (and with ``scale``, a uniform scale: a similarity).

    Returns the moved points and their mean distance to the reference.
    """
    R, s, mu_y, mu_r = _similarity_fit(Y, reference, scale)
    moved = s * (np.asarray(Y, dtype=np.float64) - mu_y) @ R + mu_r
    return moved, float(np.linalg.norm(moved - reference, axis=1).mean())


def alignment_errors(tracks: np.ndarray, reference: np.ndarray, scale: bool = True) -> np.ndarray:
    """Per frame, the mean distance of ``tracks`` (T, N, d) to ``reference`` (T, N, d) after
    each frame's best similarity (``scale``) or rigid motion, reflections allowed: what
    :func:`procrustes` reports, for every frame at once.

    Returns
    -------
    ndarray, shape (T,), in the units of ``reference``.
    """
    Y = np.asarray(tracks, dtype=np.float64)
    ref = np.asarray(reference, dtype=np.float64)
    if Y.shape != ref.shape or Y.ndim != 3:
        raise CaptureError(f"alignment_errors: shapes {Y.shape} and {ref.shape}; expected two equal (T, N, d)")
    A = Y - Y.mean(axis=1, keepdims=True)
    B = ref - ref.mean(axis=1, keepdims=True)
    U, S, Vt = np.linalg.svd(np.einsum("tni,tnj->tij", A, B))
    s = S.sum(axis=1) / np.maximum((A ** 2).sum(axis=(1, 2)), 1e-300) if scale else np.ones(len(Y))
    moved = s[:, None, None] * A @ (U @ Vt)
    return np.linalg.norm(moved - B, axis=-1).mean(axis=1)


def join_pieces(pieces: list[np.ndarray]) -> np.ndarray:
    """Tracks localized in consecutive pieces (each (T_k, N, d), consistent within itself)
    joined into one: each piece moved whole by the rigid motion (or reflection) that puts
    its first frame on the previous piece's last, as :func:`localize_sequence` aligns each
    frame to the one before.

    Returns
    -------
    ndarray, shape (sum T_k, N, d)
    """
    out = []
    for piece in pieces:
        piece = np.asarray(piece, dtype=np.float64)
        if out and len(piece):
            R, _, mu_y, mu_r = _similarity_fit(piece[0], out[-1][-1], scale=False)
            piece = (piece - mu_y) @ R + mu_r
        if len(piece):
            out.append(piece)
    if not out:
        raise CaptureError("no frames to join")
    return np.concatenate(out)


def fit_residuals(readings: np.ndarray, tracks: np.ndarray) -> np.ndarray:
    """Per frame, the root mean square, metres, of each pair's reading (averaged over its two
    directions; calibrated readings) less the distance the tracks put between its motes.

    Parameters
    ----------
    readings : ndarray, shape (T, N, N)
    tracks : ndarray, shape (T, N, d)

    Returns
    -------
    ndarray, shape (T,); NaN for a frame with no pair read.
    """
    A = pair_average(readings)
    placed = np.linalg.norm(tracks[:, :, None] - tracks[:, None], axis=-1)
    i, j = np.triu_indices(A.shape[1], 1)
    err = (placed - A)[:, i, j]
    read = np.isfinite(err).sum(axis=1)
    total = np.where(np.isfinite(err), err ** 2, 0.0).sum(axis=1)
    return np.where(read > 0, np.sqrt(total / np.maximum(read, 1)), np.nan)


def calibrate_gains(readings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Readings (T, N, N) corrected for each mote's transmit-minus-receive gain.

    A mote that transmits strongly and receives weakly reads near in one direction and far
    in the other: ``log D_ij - log D_ji = a_j - a_i`` for every pair, whatever the distance.
    The ``a`` (one per mote, up to a constant) are the least-squares fit to those log ratios,
    pooled over the take (a mote keeps its radio), and each reading is moved by half the
    difference: ``log D'_ij = log D_ij - (a_j - a_i) / 2``, after which the two readings of a
    pair agree but for noise. The gains' symmetric part (transmit plus receive) scales both
    readings of a pair alike and no ratio shows it.

    Returns
    -------
    corrected : ndarray, shape (T, N, N)
    a : ndarray, shape (N,)
        Natural-log units, mean zero.
    """
    R = np.asarray(readings, dtype=np.float64)
    if R.ndim != 3 or R.shape[1] != R.shape[2]:
        raise CaptureError(f"readings: expected (frames, N, N), got shape {R.shape}")
    n = R.shape[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        L = np.where(R > 0, np.log(R), np.nan)
        Rt = np.transpose(R, (0, 2, 1))
        ratio = L - np.transpose(L, (0, 2, 1))
        # A reading's error is about the same in metres at any distance, so its log is
        # noisier the nearer the pair: a ratio weighs by the inverse of its variance, ~ D_ij D_ji
        # (a pair 10 cm apart reads ratios 5 times as noisy as one 50 cm apart).
        weight = np.where(np.isfinite(ratio), R * Rt, 0.0)
        total = weight.sum(axis=0)
        M = np.where(total > 0, (weight * np.where(np.isfinite(ratio), ratio, 0.0)).sum(axis=0)
                     / np.where(total > 0, total, 1.0), np.nan)
    i, j = np.nonzero(np.triu(np.isfinite(M), 1))
    if len(i) == 0:
        return R.copy(), np.zeros(n)
    A = np.zeros((len(i), n))
    A[np.arange(len(i)), j] = 1.0
    A[np.arange(len(i)), i] = -1.0
    # Each pair weighs by the summed weights of the frames that read it both ways; the
    # minimum-norm solution has mean zero (the constant is what no ratio fixes).
    w = np.sqrt(total[i, j])
    a = np.linalg.lstsq(A * w[:, None], M[i, j] * w, rcond=None)[0]
    a -= a.mean()
    return R * np.exp(-(a[None, :] - a[:, None]) / 2.0)[None], a


@dataclass
class SensorCalibration:
    """Each mote's radio over a take, as it bends the readings: ``log D_ij = log d_ij +
    b_i + b_j + (a_j - a_i) / 2``, natural-log units, each vector of mean zero (a scale no
    reading fixes).

    Attributes
    ----------
    gain_difference : ndarray, shape (N,)
        ``a``: receive minus transmit gain; what makes a pair's two readings differ.
    gain_sum : ndarray, shape (N,)
        ``b``: half of transmit plus receive gain; it scales both readings of every pair the
        mote is in alike (zeros where it was not estimated).
    """

    gain_difference: np.ndarray
    gain_sum: np.ndarray

    def apply(self, readings: np.ndarray) -> np.ndarray:
        """Readings (..., N, N) with both gains taken out: the two readings of a pair then
        agree but for noise, and each is its pair's distance."""
        a, b = np.asarray(self.gain_difference), np.asarray(self.gain_sum)
        return np.asarray(readings, dtype=np.float64) * np.exp(-(a[None, :] - a[:, None]) / 2.0
                                                                - (b[:, None] + b[None, :]))

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"gain_difference": np.asarray(self.gain_difference, dtype=np.float64),
                "gain_sum": np.asarray(self.gain_sum, dtype=np.float64)}

    @classmethod
    def from_arrays(cls, arrays: dict) -> SensorCalibration:
        return cls(np.asarray(arrays["gain_difference"], dtype=np.float64),
                   np.asarray(arrays["gain_sum"], dtype=np.float64))


def pair_average(readings: np.ndarray) -> np.ndarray:
    """Each pair's two readings (..., N, N) averaged; the one heard where the other was lost
    (NaN where neither was)."""
    R = np.asarray(readings, dtype=np.float64)
    Rt = np.swapaxes(R, -1, -2)
    with np.errstate(invalid="ignore"):
        return np.where(np.isnan(R), Rt, np.where(np.isnan(Rt), R, 0.5 * (R + Rt)))


def fit_gain_sums(readings: np.ndarray, positions: np.ndarray, prior_sd: float | None = None,
                  iterations: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Each mote's gain sum ``b`` fitted jointly with the positions of the frames given.

    Where ``D_ij = exp(b_i + b_j) d_ij`` and the readings are (their gain differences taken
    out) symmetric but for noise, a mote's ``b`` stretches all its distances alike, which
    no placement of it can mimic once the frame has more pairs than the placement has
    freedom: with the positions free the ``b`` are observable, and better the more frames
    they are held over (a mote keeps its radio). Sparse nonlinear least squares
    (``scipy.optimize.least_squares``) over every pair read in every frame, from ``b = 0``
    and the ``positions`` given; the mean of ``b`` is held at zero.

    Parameters
    ----------
    readings : ndarray, shape (T, N, N)
        Metres, NaN where lost, gain differences already taken out.
    positions : ndarray, shape (T, N, d)
        A starting localization of the same frames.
    prior_sd : float, optional
        The spread expected of ``b`` (natural-log units): each ``b`` is drawn towards zero as
        a Gaussian prior of that deviation would, against the readings' noise as the starting
        localization leaves it. Where the frames hold one pose the ``b`` are nearly
        interchangeable with the placement, and this keeps noise from driving them.
    iterations : int
        Evaluations of the least-squares solver at most.

    Returns
    -------
    b : ndarray, shape (N,)
    positions : ndarray, shape (T, N, d)
        The frames' positions fitted with it.
    """
    from scipy.optimize import least_squares
    from scipy.sparse import coo_matrix

    P0 = np.asarray(positions, dtype=np.float64)
    n_frames, n, d = P0.shape
    A = pair_average(readings)
    i, j = np.triu_indices(n, 1)
    observed = A[:, i, j]
    tt, pp = np.nonzero(np.isfinite(observed))
    target = observed[tt, pp]
    first, second = i[pp], j[pp]
    nx = n_frames * n * d
    m = len(target)
    # A residual holds the mean of b at zero, weighted like many readings.
    anchor = 10.0
    prior = 0.0

    def split(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return z[:nx].reshape(n_frames, n, d), z[nx:]

    def fun(z: np.ndarray) -> np.ndarray:
        X, b = split(z)
        dist = np.linalg.norm(X[tt, first] - X[tt, second], axis=1)
        return np.concatenate([np.exp(b[first] + b[second]) * dist - target, [anchor * b.sum()], prior * b])

    rows_xy = np.repeat(np.arange(m), 2 * d)
    rows = np.concatenate([rows_xy, np.repeat(np.arange(m), 2), np.full(n, m), m + 1 + np.arange(n)])
    base_i, base_j = (tt * n + first) * d, (tt * n + second) * d
    cols_x = np.stack([base_i[:, None] + np.arange(d), base_j[:, None] + np.arange(d)], axis=1).reshape(m, -1)
    cols = np.concatenate([cols_x.ravel(), np.stack([nx + first, nx + second], axis=1).ravel(), nx + np.arange(n),
                           nx + np.arange(n)])

    def jac(z: np.ndarray):
        X, b = split(z)
        diff = X[tt, first] - X[tt, second]
        dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-12)
        s = np.exp(b[first] + b[second])
        g = (s / dist)[:, None] * diff
        vals = np.concatenate([np.concatenate([g, -g], axis=1).ravel(), np.repeat(s * dist, 2), np.full(n, anchor),
                               np.full(n, prior)])
        return coo_matrix((vals, (rows, cols)), shape=(m + 1 + n, nx + n)).tocsr()

    z0 = np.concatenate([P0.ravel(), np.zeros(n)])
    solution = least_squares(fun, z0, jac=jac, method="trf", tr_solver="lsmr", x_scale="jac", max_nfev=iterations)
    if prior_sd and m:
        # The prior weighs against the readings' noise, which the fit without it leaves.
        noise = float(np.sqrt(np.mean(solution.fun[:m] ** 2)))
        if noise > 0:
            prior = noise / prior_sd
            solution = least_squares(fun, z0, jac=jac, method="trf", tr_solver="lsmr", x_scale="jac",
                                     max_nfev=iterations)
    X, b = split(solution.x)
    return b - b.mean(), X


def scales_observable(n: int, d: int) -> bool:
    """Whether one frame of ``n`` motes in ``d`` dimensions has more pairs than its placement
    has freedom by at least ``n`` (one gain sum per mote)."""
    return n * (n - 1) // 2 - (d * n - d * (d + 1) // 2) >= n


def calibrate_sensors(readings: np.ndarray, params: SensorLocalizationParams | None = None) -> SensorCalibration:
    """Each mote's gains over a take of readings (T, N, N): the difference from the ratios of
    every frame's readings (:func:`calibrate_gains`), then, with ``params.calibrate_scales``
    and enough motes (:func:`scales_observable`), the sum jointly with the positions of
    ``params.calibration_frames`` frames spread over the take (:func:`fit_gain_sums`)."""
    params = params or SensorLocalizationParams()
    R = np.asarray(readings, dtype=np.float64)
    corrected, a = calibrate_gains(R)
    n = R.shape[1]
    b = np.zeros(n)
    if params.calibrate_scales and len(R) and scales_observable(n, params.n_components):
        frames = np.unique(np.linspace(0, len(R) - 1, min(len(R), max(1, params.calibration_frames))).astype(int))
        start = np.stack([localize(corrected[t], params, calibrated=True)[0] for t in frames])
        # Transmit and receive gains vary alike and apart: then b = (tx + rx) / 2 spreads half
        # as far as a = rx - tx, which the ratios measured.
        b, _ = fit_gain_sums(corrected[frames], start, prior_sd=float(np.std(a)) / 2.0)
    return SensorCalibration(a, b)


def localize_sequence(readings: np.ndarray, params: SensorLocalizationParams | None = None,
                      calibration: SensorCalibration | None = None, progress=None) -> np.ndarray:
    """Every frame of ``readings`` (T, N, N) localized and aligned to the frame before
    (:func:`procrustes`), so that each sensor is one track.

    With ``params.calibrate_gains`` the readings are first corrected for the motes' gains:
    ``calibration`` where given (a take localized in pieces shares one), else
    :func:`calibrate_sensors` of these readings.

    Returns
    -------
    ndarray, shape (T, N, n_components)
    """
    readings = np.asarray(readings, dtype=np.float64)
    if readings.ndim != 3:
        raise CaptureError(f"readings: expected (frames, N, N), got shape {readings.shape}")
    params = params or SensorLocalizationParams()
    calibrated = bool(params.calibrate_gains and len(readings))
    if calibrated:
        calibration = calibration or calibrate_sensors(readings, params)
        readings = calibration.apply(readings)
    out = np.zeros((len(readings), readings.shape[1], params.n_components))
    previous = None
    unheard = np.isnan(readings) & np.isnan(np.transpose(readings, (0, 2, 1)))
    unheard[:, np.arange(readings.shape[1]), np.arange(readings.shape[1])] = False
    for t, D in enumerate(readings):
        try:
            # Where pairs went unheard the frame's geometry can be loose (a limb known only
            # by its near pairs bends where nothing holds it): the frame before is a second
            # start. Where every pair was heard it changed nothing and costs a fit.
            Y, _ = localize(D, params, calibrated, previous if unheard[t].any() else None)
        except CaptureError as exc:
            raise CaptureError(f"frame {t}: {exc}") from exc
        if previous is not None:
            Y, _ = procrustes(Y, previous)
        out[t] = previous = Y
        if progress is not None:
            progress(t + 1, len(readings))
    return out


def _named(tracks: np.ndarray, names: list[str], *wanted: str) -> np.ndarray | None:
    """The mean track (T, d) of the motes named, or None where one is missing."""
    if not all(w in names for w in wanted):
        return None
    return np.mean([tracks[:, names.index(w)] for w in wanted], axis=0)


def upright_tracks(tracks: np.ndarray, names: list[str]) -> tuple[np.ndarray, dict]:
    """Tracks of motes on a body turned to stand in a Y-up world, facing +Z, feet on Y = 0.

    Localization leaves the body in some frame of its own, possibly mirrored. The motes named
    for canonical joints set the axes: up from the pelvis to the neck (or the chest, or the
    head), the body's right from the left to the right hip (or shoulder), and forward from
    the way the limbs bend (toes, knees, elbows), which also says whether the localization
    mirrored the body: on a real body, facing +Z with Y up, the right is -X (so the motes'
    names stay true to their sides). The lowest mote over the take is put on the floor and the first frame's pelvis
    over the origin.

    Parameters
    ----------
    tracks : ndarray, shape (T, N, 3)
    names : list of str, length N
        Canonical joint names for motes on joints (``pelvis``, ``left_hip``, ...).

    Returns
    -------
    tracks : ndarray, shape (T, N, 3)
    info : dict
        ``mirrored`` (the localization's mirror image was undone), ``facing_known`` (False:
        no limb named to say which way is forward, so a mirror image could not be told).

    Raises
    ------
    CaptureError
        Where the motes name no trunk (pelvis and neck, chest or head) and no pair of hips
        or shoulders.
    """
    T = np.asarray(tracks, dtype=np.float64)
    names = list(names)
    if T.ndim != 3 or T.shape[2] != 3 or T.shape[1] != len(names):
        raise CaptureError(f"tracks: expected (frames, {len(names)}, 3), got shape {T.shape}")
    pelvis = _named(T, names, "pelvis")
    top = next((x for x in (_named(T, names, k) for k in ("neck", "chest", "head")) if x is not None), None)
    left = next((x for x in (_named(T, names, k) for k in ("left_hip", "left_shoulder")) if x is not None), None)
    right = next((x for x in (_named(T, names, k) for k in ("right_hip", "right_shoulder")) if x is not None), None)
    if pelvis is None or top is None or left is None or right is None:
        raise CaptureError("the motes name no pelvis with a neck, chest or head and no pair of hips or shoulders: "
                           "nothing says which way the body stands")
    up = (top - pelvis).mean(axis=0)
    up /= max(np.linalg.norm(up), 1e-12)
    body_right = (right - left).mean(axis=0)
    body_right -= body_right @ up * up
    body_right /= max(np.linalg.norm(body_right), 1e-12)
    x_axis = -body_right
    z_axis = np.cross(x_axis, up)
    # Forward, as a body bends: toes ahead of the ankles, knees ahead of the hip-ankle line,
    # elbows behind the shoulder-wrist line. Over a take their sum was ahead by at least
    # 0.11 m in every one of ../shared/data's 181 takes; each alone came within 1 mm of zero.
    cues = []
    for side in ("left", "right"):
        for a, b, c, sign in (("ankle", "toe", None, 1.0), ("hip", "knee", "ankle", 1.0),
                              ("shoulder", "elbow", "wrist", -1.0)):
            parts = [f"{side}_{x}" for x in (a, b, c) if x]
            if all(p in names for p in parts):
                first, middle = T[:, names.index(parts[0])], T[:, names.index(parts[1])]
                base = first if c is None else 0.5 * (first + T[:, names.index(parts[2])])
                cues.append(sign * (middle - base).mean(axis=0))
    mirrored = bool(cues) and float(np.sum(cues, axis=0) @ z_axis) < 0
    if mirrored:
        z_axis = -z_axis
    out = T @ np.stack([x_axis, up, z_axis]).T
    out[..., 1] -= out[..., 1].min()
    out[..., [0, 2]] -= out[0, names.index("pelvis")][[0, 2]]
    return out, {"mirrored": mirrored, "facing_known": bool(cues)}


def model_joint_motes(names: list[str]) -> dict[str, int]:
    """Which mote stands for each joint of the tracked body model
    (``capture.tracking.MODEL_JOINTS``): the one named for it, the toes for the feet's tips."""
    where = {n: i for i, n in enumerate(names)}
    for side in ("left", "right"):
        if f"{side}_toe" in where:
            where.setdefault(f"{side}_ankle_end", where[f"{side}_toe"])
    return where


def motion_from_sensor_tracks(tracks: np.ndarray, names: list[str], frame_rate: float):
    """A :class:`~pdbv.ingest.Motion` from the tracks of motes on joints (canonical names), over
    the joints of the tracked body model (``capture.tracking.MODEL_PARENTS``) that have a mote
    and whose parents do (the toes as the feet's end sites); each bone at its median length.

    Parameters
    ----------
    tracks : ndarray, shape (T, N, 3)
        Upright tracks (:func:`upright_tracks`), metres.
    names : list of str, length N

    Returns
    -------
    motion : Motion
    joints : list of str
        The model joints it covers.

    Raises
    ------
    CaptureError
        Where no mote sits on the pelvis, the root of the model.
    """
    from .tracking import MODEL_PARENTS, motion_from_joint_positions

    where = model_joint_motes(names)
    if "pelvis" not in where:
        raise CaptureError("no mote on the pelvis: a motion needs its root")
    joints: list[str] = []
    for joint, parent in MODEL_PARENTS.items():
        if joint in where and (parent is None or parent in joints):
            joints.append(joint)
    parents = np.array([-1 if MODEL_PARENTS[j] is None else joints.index(MODEL_PARENTS[j]) for j in joints])
    positions = np.asarray(tracks, dtype=np.float64)[:, [where[j] for j in joints]]
    motion = motion_from_joint_positions(joints, parents, positions, frame_rate)
    motion.metadata["source"] = "capture (body-worn sensors)"
    return motion, joints


@dataclass
class SensorReadingParams:
    """A simulated radio between body-worn motes.

    A mote i's signal heard by mote j falls off with distance (log-distance path loss,
    ``RSS = tx_i + rx_j - 10 eta log10(d_ij)``); turned back into a distance with the nominal
    gains, the reading is ``d_ij * 10**(-(tx_i + rx_j) / (10 eta))`` plus the reading's
    noise: each mote's gains scale every reading it takes part in, so ``D_ij != D_ji``.

    Attributes
    ----------
    noise_m : float
        Standard deviation of a reading's error, metres.
    asymmetry : float
        Typical relative difference of the two readings of a pair from the motes' gains,
        ``|D_ij - D_ji| / d_ij`` (its standard deviation, noise aside).
    dropout : float
        Share of readings lost (NaN).
    max_range : float or None
        Metres beyond which nothing is heard.
    path_loss_exponent : float
        ``eta``: how the gains, in dB, become factors on distance.
    """

    noise_m: float = 0.02
    asymmetry: float = 0.10
    dropout: float = 0.0
    max_range: float | None = None
    path_loss_exponent: float = 2.0


def simulate_readings(positions: np.ndarray, params: SensorReadingParams | None = None,
                      random_state: int = 0) -> np.ndarray:
    """Pairwise readings of sensors at ``positions`` (T, N, d) or (N, d), metres.

    Each mote keeps its transmit and receive gain over the take (drawn once); noise and
    dropout are drawn per reading.

    Returns
    -------
    ndarray, shape (T, N, N) (or (N, N) for one frame): NaN on the diagonal and where lost.
    """
    params = params or SensorReadingParams()
    P = np.asarray(positions, dtype=np.float64)
    single = P.ndim == 2
    if single:
        P = P[None]
    if P.ndim != 3 or P.shape[1] < 2:
        raise CaptureError(f"positions: expected (frames, N, d) or (N, d), got shape {np.shape(positions)}")
    for name, value in (("noise_m", params.noise_m), ("asymmetry", params.asymmetry)):
        if not value >= 0:
            raise CaptureError(f"{name} must be at least 0, got {value}")
    if not 0 <= params.dropout < 1:
        raise CaptureError(f"dropout must be in [0, 1), got {params.dropout}")
    rng = np.random.default_rng(random_state)
    n = P.shape[1]
    eta10 = 10.0 * params.path_loss_exponent
    # A gain of g dB scales a reading by 10**(-g / (10 eta)), about 1 - g ln10 / (10 eta).
    # A pair's two readings differ by (tx_i - tx_j) + (rx_j - rx_i) dB: four draws of std
    # sigma differ with std 2 sigma, so this sigma gives the asymmetry asked.
    sigma_gain = params.asymmetry / 2.0 * eta10 / math.log(10.0)
    tx, rx = rng.normal(0.0, sigma_gain, n), rng.normal(0.0, sigma_gain, n)
    d = np.linalg.norm(P[:, :, None, :] - P[:, None, :, :], axis=-1)
    D = d * 10.0 ** (-(tx[:, None] + rx[None, :]) / eta10)[None]
    D = np.maximum(D + rng.normal(0.0, params.noise_m, d.shape), 0.0)
    lost = rng.random(d.shape) < params.dropout
    if params.max_range is not None:
        lost |= d > params.max_range
    D[lost] = np.nan
    D[:, np.arange(n), np.arange(n)] = np.nan
    return D[0] if single else D


# The body's bones as pairs of canonical joints, the limbs' first: where surface sensors go.
BODY_BONES = (("left_shoulder", "left_elbow"), ("right_shoulder", "right_elbow"), ("left_elbow", "left_wrist"),
              ("right_elbow", "right_wrist"), ("left_hip", "left_knee"), ("right_hip", "right_knee"),
              ("left_knee", "left_ankle"), ("right_knee", "right_ankle"), ("pelvis", "chest"), ("chest", "neck"),
              ("neck", "head"), ("left_collar", "left_shoulder"), ("right_collar", "right_shoulder"))


def body_sensor_positions(joints: dict[str, np.ndarray], n_sensors: int, surface: float = 0.05,
                          random_state: int = 0) -> tuple[np.ndarray, list[str]]:
    """Where ``n_sensors`` motes sit on a moving body: on its joints first (in name order),
    then on the bones' surface (round the :data:`BODY_BONES` in turn, each at a drawn place
    along the bone and ``surface`` metres off its axis in a drawn direction fixed to the bone).

    Parameters
    ----------
    joints : {canonical name: ndarray (T, 3)}
        World positions, metres (:func:`pdbv.ingest.canonical_joint_positions`).
    n_sensors : int

    Returns
    -------
    positions : ndarray, shape (T, n_sensors, 3)
    names : list of str
        The joint, or ``"<parent>-<child>@<fraction>"`` for a surface mote.
    """
    if n_sensors < 3:
        raise CaptureError(f"n_sensors={n_sensors}: at least 3")
    names = sorted(joints)
    out, labels = [np.asarray(joints[n], dtype=np.float64) for n in names[:n_sensors]], names[:n_sensors]
    bones = [b for b in BODY_BONES if b[0] in joints and b[1] in joints]
    if len(out) < n_sensors and not bones:
        raise CaptureError(f"{n_sensors} sensors asked for, {len(out)} joints and no known bone to put the rest on")
    rng = np.random.default_rng(random_state)
    k = 0
    while len(out) < n_sensors:
        a, b = bones[k % len(bones)]
        A, B = np.asarray(joints[a], dtype=np.float64), np.asarray(joints[b], dtype=np.float64)
        u = float(rng.uniform(0.2, 0.8))
        axis = B - A
        axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
        # A direction off the axis, carried by the bone: the drawn vector made perpendicular
        # to the axis in every frame (a mote strapped to the limb turns with it, roughly).
        side = np.cross(axis, rng.normal(size=3))
        side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-12)
        out.append(A + u * (B - A) + surface * side)
        labels.append(f"{a}-{b}@{u:.2f}")
        k += 1
    return np.stack(out, axis=1), labels
