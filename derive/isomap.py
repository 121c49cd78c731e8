"""Isomap, spatio-temporal Isomap (Jenkins 2003, chapter 3) and a PCA baseline.

Estimators follow scikit-learn: parameters in the constructor, ``fit`` / ``fit_transform``,
learned state in attributes ending in ``_``.

- :class:`SpatialIsomap`: K nearest neighbours, all-pairs shortest paths, classical MDS.
- :class:`SegmentedSTIsomap` (3.3.5): points are time-normalized segments in temporal
  order; segmented common temporal neighbours (SCTN: ``y in nbhd(x)`` and
  ``y+1 in nbhd(x+1)``) have their distances divided by ``c_ctn``, adjacent temporal
  neighbours (consecutive segments of one clip) by ``c_atn``.
- :class:`ContinuousSTIsomap` (3.3.4): points are frames; distances between temporal
  windows; CTNs are the K nearest *nontrivial* neighbours; Landmark MDS (MaxMin landmarks)
  above ``exact_max`` points.
- :class:`PCAEmbedding`: the linear baseline.

Disconnected neighbourhood graphs (spatial Isomap has them; ST-Isomap over several clips
can too) are handled by ``components``: ``"link"`` (default) adds, until the graph is
connected, the shortest Euclidean edge between each smaller component and the rest;
``"separate"`` embeds each component on its own and places them apart along the first
axis. Either way ``n_graph_components_`` reports how many there were. Never a crash,
never a silent NaN.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.sparse.linalg import eigsh

from .errors import DeriveError

# -- building blocks -----------------------------------------------------------------------


def pairwise_distances(X: np.ndarray, Y: np.ndarray | None = None) -> np.ndarray:
    """Euclidean distances between rows of X (N, d) and Y (M, d), float64, shape (N, M)."""
    X = np.asarray(X, dtype=np.float64)
    Y = X if Y is None else np.asarray(Y, dtype=np.float64)
    sq = X @ Y.T
    sq *= -2.0
    sq += np.einsum("ij,ij->i", X, X)[:, None]
    sq += np.einsum("ij,ij->i", Y, Y)[None, :]
    np.maximum(sq, 0.0, out=sq)
    return np.sqrt(sq, out=sq)


def _neighbour_points(X: np.ndarray, k: int) -> np.ndarray:
    """X as float64 rows, refused when it has no k neighbours per row."""
    X = np.asarray(X, dtype=np.float64)
    if k >= len(X):
        raise DeriveError(f"n_neighbors={k} must be smaller than the number of points ({len(X)})")
    return X


def knn(X: np.ndarray, k: int, block: int = 2048) -> tuple[np.ndarray, np.ndarray]:
    """The k nearest neighbours of every row of X (self excluded), exact.

    Candidates come from float32 distances in row blocks (memory ``block x N``); the
    distances returned are recomputed in float64.

    Returns
    -------
    indices, distances : ndarray, shape (N, k), sorted by distance
    """
    X = _neighbour_points(X, k)
    n = len(X)
    x32 = X.astype(np.float32)
    sq32 = np.einsum("ij,ij->i", x32, x32)
    sq64 = np.einsum("ij,ij->i", X, X)
    extra = min(n - 1, k + 8)  # a margin for float32 ties and round-off
    indices = np.empty((n, k), dtype=np.int64)
    distances = np.empty((n, k))
    for s in range(0, n, block):
        e = min(n, s + block)
        d2 = x32[s:e] @ x32.T  # in place from here: temporaries of N^2 floats cost more than the product
        d2 *= -2.0
        d2 += sq32[s:e, None]
        d2 += sq32[None, :]
        d2[np.arange(e - s), np.arange(s, e)] = np.inf
        part = np.argpartition(d2, extra - 1, axis=1)[:, :extra]
        for a in range(s, e, 256):  # exact float64 distances, a few rows at a time
            b = min(e, a + 256)
            cand = part[a - s:b - s]
            dots = np.einsum("ij,ikj->ik", X[a:b], X[cand])
            exact = np.sqrt(np.maximum(sq64[a:b, None] + sq64[cand] - 2.0 * dots, 0.0))
            order = np.argsort(exact, axis=1, kind="stable")[:, :k]
            indices[a:b] = np.take_along_axis(cand, order, 1)
            distances[a:b] = np.take_along_axis(exact, order, 1)
    return indices, distances


def _first_per_clip(order: np.ndarray, clip_ids: np.ndarray, k: int, per_clip: int,
                    valid: np.ndarray | None = None) -> np.ndarray:
    """Per row of ``order`` (candidate rows, nearest first): the columns of the first k
    candidates taken with at most ``per_clip`` from one clip, then, where fewer, the nearest
    of the others (``valid`` False marks a column that is no candidate, such as the row
    itself; those come last)."""
    cand = clip_ids[order]
    by_clip = np.argsort(cand, axis=1, kind="stable")  # within a clip, still nearest first
    sorted_clips = np.take_along_axis(cand, by_clip, 1)
    positions = np.broadcast_to(np.arange(cand.shape[1]), cand.shape)
    starts = np.where(np.diff(sorted_clips, axis=1, prepend=-1) != 0, positions, 0)
    rank = np.empty_like(by_clip)  # each candidate's rank among the row's candidates of its clip
    np.put_along_axis(rank, by_clip, positions - np.maximum.accumulate(starts, axis=1), 1)
    keep = rank < per_clip
    if valid is not None:
        keep &= valid
    return np.argsort(~keep, axis=1, kind="stable")[:, :k]


def knn_per_clip(X: np.ndarray, k: int, clips: np.ndarray, per_clip: int, block: int | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The k nearest neighbours of every row of X (self excluded) with at most ``per_clip``
    of them from any one clip (its own among them): the nearest rows, passing over a row
    once ``per_clip`` nearer ones of its clip are taken. Where the clips hold fewer than k
    such rows (fewer than k / ``per_clip`` clips), the nearest of the rows passed over
    make up the k.

    Exact, in one pass over the distances (float64, ``block`` rows at a time, memory
    ``block x N``): whatever the answer, it lies among each clip's k nearest of the row, so
    those are gathered and the k chosen from them.

    Returns
    -------
    indices, distances : ndarray, shape (N, k), sorted by distance
    """
    X = _neighbour_points(X, k)
    n = len(X)
    if per_clip < 1:
        raise DeriveError(f"at most per_clip neighbours from a clip must be at least 1, got {per_clip}")
    if len(clips) != n:
        raise DeriveError(f"clips has {len(clips)} entries for {n} points")
    if per_clip >= k:
        return knn(X, k)
    # Codes by first appearance: clip names need not be sortable (a synthesis's can be None).
    codes: dict = {}
    clip_ids = np.array([codes.setdefault(c, len(codes)) for c in np.asarray(clips).tolist()], dtype=np.int64)
    by_clip = np.argsort(clip_ids, kind="stable")  # columns in clip order: each clip a slice
    bounds = np.flatnonzero(np.diff(clip_ids[by_clip], prepend=-1, append=-1) != 0)
    column_of = np.argsort(by_clip)
    xs = X[by_clip]
    sq = np.einsum("ij,ij->i", X, X)
    sq_cols = sq[by_clip]
    if block is None:
        block = max(1, min(n, (1 << 24) // n))
    indices = np.empty((n, k), dtype=np.int64)
    distances = np.empty((n, k))
    for s in range(0, n, block):
        e = min(n, s + block)
        d2 = X[s:e] @ xs.T  # in place from here: temporaries of block x N floats cost more than the product
        d2 *= -2.0
        d2 += sq[s:e, None]
        d2 += sq_cols[None, :]
        d2[np.arange(e - s), column_of[s:e]] = np.inf
        cand = np.concatenate([np.broadcast_to(np.arange(a, b), (e - s, b - a)) if b - a <= k
                               else a + np.argpartition(d2[:, a:b], k - 1, axis=1)[:, :k]
                               for a, b in zip(bounds[:-1], bounds[1:], strict=True)], axis=1)
        cand_d = np.take_along_axis(d2, cand, 1)
        nearest_first = np.argsort(cand_d, axis=1, kind="stable")
        cand, cand_d = np.take_along_axis(cand, nearest_first, 1), np.take_along_axis(cand_d, nearest_first, 1)
        first = np.sort(_first_per_clip(by_clip[cand], clip_ids, k, per_clip, np.isfinite(cand_d)), axis=1)
        indices[s:e] = by_clip[np.take_along_axis(cand, first, 1)]
        distances[s:e] = np.sqrt(np.maximum(np.take_along_axis(cand_d, first, 1), 0.0))
    return indices, distances


def knn_from_distances(D: np.ndarray, k: int, overwrite: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The k nearest neighbours from a full distance matrix (self excluded; ``overwrite``
    lets it put infinities on D's diagonal instead of copying D)."""
    n = len(D)
    if k >= n:
        raise DeriveError(f"n_neighbors={k} must be smaller than the number of points ({n})")
    work = D if overwrite else D.copy()
    np.fill_diagonal(work, np.inf)
    part = np.argpartition(work, k - 1, axis=1)[:, :k]
    dist = np.take_along_axis(work, part, 1)
    order = np.argsort(dist, axis=1, kind="stable")
    return np.take_along_axis(part, order, 1), np.take_along_axis(dist, order, 1)


def symmetric_graph(n: int, rows, cols, weights) -> csr_matrix:
    """Undirected weighted graph; for a pair given twice the smaller weight wins."""
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    weights = np.asarray(weights, dtype=np.float64)
    keep = rows != cols
    r = np.concatenate([rows[keep], cols[keep]])
    c = np.concatenate([cols[keep], rows[keep]])
    w = np.concatenate([weights[keep], weights[keep]])
    # Tiny positive floor: a zero weight would read as "no edge" in a sparse matrix.
    w = np.maximum(w, 1e-12)
    order = np.lexsort((w, c, r))
    r, c, w = r[order], c[order], w[order]
    first = np.ones(len(r), dtype=bool)
    first[1:] = (r[1:] != r[:-1]) | (c[1:] != c[:-1])
    return coo_matrix((w[first], (r[first], c[first])), shape=(n, n)).tocsr()


def link_components(graph: csr_matrix, X: np.ndarray | None = None, D: np.ndarray | None = None
                    ) -> tuple[csr_matrix, int, list[tuple[int, int]]]:
    """Connect a graph's components: every pair of components gets its shortest Euclidean
    edge (as scikit-learn's Isomap does), so no geodesic has to detour through a third one.

    Returns the connected graph, the number of components before, and the added edges.
    """
    n_comp, labels = connected_components(graph, directed=False)
    if n_comp == 1:
        return graph, 1, []
    members = [np.flatnonzero(labels == c) for c in range(n_comp)]
    rows, cols, weights = [], [], []
    for a in range(n_comp):
        for b in range(a + 1, n_comp):
            ia, ib = members[a], members[b]
            d = D[np.ix_(ia, ib)] if D is not None else pairwise_distances(X[ia], X[ib])
            i, j = np.unravel_index(int(np.argmin(d)), d.shape)
            rows.append(int(ia[i]))
            cols.append(int(ib[j]))
            weights.append(float(d[i, j]))
    coo = graph.tocoo()
    linked = symmetric_graph(graph.shape[0], np.concatenate([coo.row, rows]), np.concatenate([coo.col, cols]),
                             np.concatenate([coo.data, weights]))
    return linked, n_comp, list(zip(rows, cols, strict=True))


def _fix_signs(vectors: np.ndarray) -> np.ndarray:
    """Deterministic eigenvector signs: the largest-magnitude entry of each is positive."""
    idx = np.argmax(np.abs(vectors), axis=0)
    signs = np.sign(vectors[idx, np.arange(vectors.shape[1])])
    signs[signs == 0] = 1
    return vectors * signs


def _top_eigen(B: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    n = len(B)
    k = min(k, n - 1) if n > 1 else 1
    if n <= 500 or k >= n - 1:
        from scipy.linalg import eigh

        w, v = eigh(B, subset_by_index=[n - k, n - 1])
    else:
        # Lanczos with a fixed start vector: deterministic, and far cheaper than a dense
        # eigendecomposition for the few components wanted.
        w, v = eigsh(B, k=k, which="LA", v0=np.ones(n) / np.sqrt(n), tol=1e-10)
    order = np.argsort(w)[::-1]
    return w[order], _fix_signs(v[:, order])


def classical_mds(D: np.ndarray, n_components: int) -> tuple[np.ndarray, np.ndarray]:
    """Classical (Torgerson) MDS of a distance matrix.

    Returns
    -------
    Y : ndarray, shape (N, n_components)
    eigenvalues : ndarray, shape (n_components,)
        Of the double-centred ``-D^2/2``; non-positive ones give zero coordinates.
    """
    if not np.isfinite(D).all():
        raise DeriveError("distance matrix has infinite entries (a disconnected graph)")
    S = np.square(D)
    n = len(S)
    if n <= 500:
        B = -0.5 * (S - S.mean(axis=0, keepdims=True) - S.mean(axis=1, keepdims=True) + S.mean())
        w, v = _top_eigen(B, n_components)
    else:
        # B = -J S J / 2 applied implicitly: forming B costs three passes over N^2 numbers.
        from scipy.sparse.linalg import LinearOperator

        r = S.mean(axis=1)
        g = r.mean()

        def matvec(x):
            x = np.ravel(x)
            sx = S @ x
            return -0.5 * (sx - r * x.sum() - (r @ x) + g * x.sum())

        op = LinearOperator((n, n), matvec=matvec, dtype=np.float64)
        k = min(n_components, n - 1)
        w, v = eigsh(op, k=k, which="LA", v0=np.ones(n) / np.sqrt(n), tol=1e-10)
        order = np.argsort(w)[::-1]
        w, v = w[order], _fix_signs(v[:, order])
    Y = v * np.sqrt(np.maximum(w, 0.0))
    if Y.shape[1] < n_components:
        Y = np.hstack([Y, np.zeros((len(Y), n_components - Y.shape[1]))])
        w = np.concatenate([w, np.zeros(n_components - len(w))])
    return Y, w


def landmark_count(n: int, landmarks: int | str) -> int:
    """Landmarks for ``n`` points: ``"auto"`` is 5 sqrt(n), between 100 and 1000 (at most n)."""
    if landmarks == "auto":
        return int(min(n, max(100, min(1000, np.sqrt(n) * 5))))
    return int(landmarks)


def maxmin_landmarks(graph: csr_matrix, n_landmarks: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """MaxMin landmark choice (de Silva & Tenenbaum): start from a seeded random point,
    then repeatedly take the point geodesically farthest from the landmarks so far.

    Returns the landmark indices and their geodesic distances to all points (M, N).
    """
    n = graph.shape[0]
    m = min(n_landmarks, n)
    # An undirected search converts the matrix to its transpose on every call (a third of
    # the time on 1,883 segments); on a graph stored in both directions (symmetric_graph's)
    # the directed search is the same search.
    directed = (graph != graph.T).nnz == 0
    rng = np.random.default_rng(seed)
    chosen = [int(rng.integers(n))]
    rows = [dijkstra(graph, directed=directed, indices=chosen[0])]
    nearest = rows[0].copy()
    for _ in range(1, m):
        nxt = int(np.argmax(nearest))
        chosen.append(nxt)
        row = dijkstra(graph, directed=directed, indices=nxt)
        rows.append(row)
        np.minimum(nearest, row, out=nearest)
    return np.array(chosen), np.vstack(rows)


def landmark_mds(landmark_distances: np.ndarray, landmarks: np.ndarray, n_components: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Landmark MDS: classical MDS of the landmarks, then distance-based triangulation of
    every point from its distances to the landmarks.

    Parameters
    ----------
    landmark_distances : ndarray, shape (M, N)
    landmarks : ndarray, shape (M,)
        Column index of each landmark.
    """
    if not np.isfinite(landmark_distances).all():
        raise DeriveError("landmark distances are infinite: the graph is disconnected (link it first)")
    delta = np.square(landmark_distances)
    lm = delta[:, landmarks]
    B = -0.5 * (lm - lm.mean(axis=0, keepdims=True) - lm.mean(axis=1, keepdims=True) + lm.mean())
    w, v = _top_eigen(B, n_components)
    positive = w > 1e-12 * max(w.max(), 1e-300)
    pinv = np.zeros_like(v)
    pinv[:, positive] = v[:, positive] / np.sqrt(w[positive])
    Y = -0.5 * (delta - delta.mean(axis=1, keepdims=True)).T @ pinv
    return Y, w


def residual_variance(geodesic: np.ndarray, Y: np.ndarray, max_points: int = 1000, seed: int = 0,
                      landmarks: np.ndarray | None = None) -> float:
    """``1 - r^2`` between geodesic and embedding distances (Tenenbaum et al.), on at most
    ``max_points`` points (a seeded random subset above that). With ``landmarks``,
    ``geodesic`` is the (M, N) landmark-to-point matrix and those pairs are compared."""
    n = len(Y)
    idx = np.arange(n) if n <= max_points else np.sort(np.random.default_rng(seed).choice(n, max_points, replace=False))
    if landmarks is not None:
        a = geodesic[:, idx].ravel()
        b = pairwise_distances(Y[landmarks], Y[idx]).ravel()
    else:
        iu = np.triu_indices(len(idx), 1)
        a = geodesic[np.ix_(idx, idx)][iu]
        b = pairwise_distances(Y[idx])[iu]
    finite = np.isfinite(a)
    if finite.sum() < 3 or np.std(a[finite]) == 0 or np.std(b[finite]) == 0:
        return 0.0
    r = np.corrcoef(a[finite], b[finite])[0, 1]
    return float(1.0 - r * r)


def _check_points(X: np.ndarray, n_neighbors: int, what: str = "points") -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise DeriveError(f"expected a 2-D array of {what}, got shape {X.shape}")
    if not np.isfinite(X).all():
        bad = int(np.argwhere(~np.isfinite(X))[0, 0])
        raise DeriveError(f"{what} contain NaN or infinity (first at row {bad})")
    if len(X) <= n_neighbors:
        raise DeriveError(f"{len(X)} {what} but n_neighbors={n_neighbors}: need more {what} than neighbours")
    if len(X) < 3:
        raise DeriveError(f"need at least 3 {what}, got {len(X)}")
    return X


def _check_clips(clips, n: int) -> np.ndarray:
    clips = np.asarray(clips if clips is not None else np.zeros(n, dtype=np.int64))
    if clips.shape != (n,):
        raise DeriveError(f"clips must label each of the {n} points, got shape {clips.shape}")
    return clips


def _atn_pairs(clips: np.ndarray) -> np.ndarray:
    """Adjacent temporal neighbours: (i, i+1) with both in the same clip."""
    same = clips[1:] == clips[:-1]
    i = np.flatnonzero(same)
    return np.stack([i, i + 1], axis=1)


COMPONENT_MODES = ("link", "separate")


class _ParamsMixin:
    """scikit-learn's ``get_params``: the constructor's arguments as they were set."""

    def get_params(self, deep: bool = False) -> dict:
        import inspect

        names = [p for p in inspect.signature(type(self).__init__).parameters if p != "self"]
        return {name: getattr(self, name) for name in names}


class _EmbeddingMixin(_ParamsMixin):
    """Shortest paths and (landmark) MDS over a built graph; shared by the estimators."""

    def _embed(self, graph: csr_matrix, X: np.ndarray | None, D: np.ndarray | None) -> np.ndarray:
        if self.components not in COMPONENT_MODES:
            raise DeriveError(f"components must be one of {', '.join(COMPONENT_MODES)}, got {self.components!r}")
        n = graph.shape[0]
        n_comp, labels = connected_components(graph, directed=False)
        self.n_graph_components_ = int(n_comp)
        self.graph_component_labels_ = labels
        self.linked_edges_ = []
        landmarks = getattr(self, "landmarks", None)
        use_landmarks = landmarks is not None and n > getattr(self, "exact_max", 0)
        if n_comp > 1 and self.components == "separate":
            return self._embed_separately(graph, labels, n_comp)
        if n_comp > 1:
            graph, _, self.linked_edges_ = link_components(graph, X=X, D=D)
        self.graph_ = graph
        if use_landmarks:
            m = self._n_landmarks(n)
            self.landmark_indices_, self.landmark_distances_ = maxmin_landmarks(graph, m, self.random_state)
            Y, w = landmark_mds(self.landmark_distances_, self.landmark_indices_, self.n_components)
            self.dist_matrix_ = None
            self.residual_variance_ = residual_variance(self.landmark_distances_, Y, seed=self.random_state,
                                                        landmarks=self.landmark_indices_)
        else:
            self.dist_matrix_ = dijkstra(graph, directed=False)
            Y, w = classical_mds(self.dist_matrix_, self.n_components)
            self.landmark_indices_ = self.landmark_distances_ = None
            self.residual_variance_ = residual_variance(self.dist_matrix_, Y, seed=self.random_state)
        self.eigenvalues_ = w
        return Y

    def _neighbors(self, X: np.ndarray, clips: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The K nearest of every point (at most ``max_neighbors_per_clip`` of one clip, where
        set), and the ``keep_neighbors`` nearest in ``kept_neighbors_`` (what the meta levels
        link segments by: the plain nearest, whatever their clips; without a cap both come
        from one search)."""
        per_clip = getattr(self, "max_neighbors_per_clip", None)
        if per_clip is not None and clips is not None:
            self.kept_neighbors_ = knn(X, min(self.keep_neighbors, len(X) - 1))[0] if self.keep_neighbors > 0 else None
            return knn_per_clip(X, self.n_neighbors, clips, per_clip)
        k = min(max(self.n_neighbors, self.keep_neighbors), len(X) - 1)
        idx, dist = knn(X, k)
        self.kept_neighbors_ = idx if self.keep_neighbors > 0 else None
        return idx[:, :self.n_neighbors], dist[:, :self.n_neighbors]

    def _n_landmarks(self, n: int) -> int:
        return landmark_count(n, self.landmarks)

    def _embed_separately(self, graph, labels, n_comp) -> np.ndarray:
        Y = np.zeros((graph.shape[0], self.n_components))
        dist = np.full((graph.shape[0], graph.shape[0]), np.inf)
        offset = 0.0
        eig = np.zeros(self.n_components)
        for c in range(n_comp):
            idx = np.flatnonzero(labels == c)
            if len(idx) == 1:
                Y[idx, 0] = offset
                dist[idx, idx] = 0
                offset += 1.0
                continue
            sub = graph[idx][:, idx]
            d = dijkstra(sub, directed=False)
            dist[np.ix_(idx, idx)] = d
            y, w = classical_mds(d, self.n_components)
            y[:, 0] += offset - y[:, 0].min()
            Y[idx] = y
            eig = np.maximum(eig, w)
            offset = Y[idx, 0].max() + max(float(d.max()), 1e-9)  # components a diameter apart
        self.graph_ = graph
        self.dist_matrix_ = dist
        self.eigenvalues_ = eig
        self.landmark_indices_ = self.landmark_distances_ = None
        finite = np.where(np.isfinite(dist), dist, np.nan)
        self.residual_variance_ = residual_variance(np.nan_to_num(finite, nan=np.inf), Y, seed=self.random_state)
        return Y

    def fit_transform(self, X, clips=None) -> np.ndarray:
        self.fit(X, clips)
        return self.embedding_


class SpatialIsomap(_EmbeddingMixin):
    """Isomap (Tenenbaum et al. 2000): K-NN graph, shortest paths, classical MDS.

    Parameters
    ----------
    n_neighbors : int
    n_components : int
    components : {"link", "separate"}
        What to do with a disconnected neighbourhood graph (see the module docstring).
    landmarks : int, "auto" or None
        None (default): exact shortest paths from every point and classical MDS. A number
        (or "auto"): Landmark Isomap with that many MaxMin landmarks, O(M N) instead of N^2.
    random_state : int
        Seeds the residual-variance subsample (and the first landmark).
    keep_neighbors : int
        Also keep each point's this many nearest (0: none), from the same search.
    max_neighbors_per_clip : int or None
        At most this many of a point's K neighbours from any one clip (its own among them;
        None: the K nearest, wherever they are). A take that repeats a movement (the steps
        of a walk) otherwise fills its segments' neighbourhoods with its own, so shortest
        paths to other takes run through a few links and the embedding separates takes
        more than movements.

    Attributes
    ----------
    embedding_ : ndarray (N, n_components)
    graph_ : csr_matrix (N, N)
    dist_matrix_ : ndarray (N, N)
        Geodesic (shortest-path) distances.
    eigenvalues_ : ndarray (n_components,)
    residual_variance_ : float
    n_graph_components_ : int
    kept_neighbors_ : ndarray (N, max(K, keep_neighbors)) or None
        Nearest first, self excluded.
    """

    def __init__(self, n_neighbors: int = 5, n_components: int = 15, components: str = "link",
                 landmarks: int | str | None = None, random_state: int = 0, keep_neighbors: int = 0,
                 max_neighbors_per_clip: int | None = None):
        self.n_neighbors = n_neighbors
        self.n_components = n_components
        self.components = components
        self.landmarks = landmarks
        self.random_state = random_state
        self.keep_neighbors = keep_neighbors
        self.max_neighbors_per_clip = max_neighbors_per_clip

    def fit(self, X, clips=None) -> SpatialIsomap:
        """Fit on points ``X (N, D)``; ``clips (N,)``, where given, is what
        ``max_neighbors_per_clip`` counts by."""
        X = _check_points(X, self.n_neighbors)
        idx, dist = self._neighbors(X, None if clips is None else _check_clips(clips, len(X)))
        n = len(X)
        rows = np.repeat(np.arange(n), self.n_neighbors)
        graph = symmetric_graph(n, rows, idx.ravel(), dist.ravel())
        self.neighbors_ = idx
        self.embedding_ = self._embed(graph, X, None)
        return self

    def embed_graph(self, graph: csr_matrix, X: np.ndarray | None = None) -> np.ndarray:
        """Isomap over a neighbourhood graph built elsewhere (for example voxel adjacency):
        shortest paths and (landmark) MDS. ``X`` links disconnected components, if any."""
        self.neighbors_ = None
        self.embedding_ = self._embed(graph.tocsr(), X, None)
        return self.embedding_


class SegmentedSTIsomap(_EmbeddingMixin):
    """Sequentially segmented spatio-temporal Isomap (seed 3.3.5).

    Parameters
    ----------
    n_neighbors : int
        K of the K-nearest-neighbour neighbourhoods (seed 5.1: 5).
    n_components : int
        Embedding dimensions (seed: 15 at the primitive level).
    c_ctn : float
        Divisor of the distances between SCTN pairs (seed: 10).
    c_atn : float
        Divisor of the distances between adjacent temporal neighbours (seed: 1).
    accentuate : float or None
        Optional non-CTN accentuation (3.3.3.1): multiply the distances of neighbourhood
        edges that are neither CTN nor ATN by this factor.
    components : {"link", "separate"}
    random_state : int
    keep_neighbors : int
        As in :class:`SpatialIsomap`.
    max_neighbors_per_clip : int or None
        At most this many of a segment's K neighbours from any one clip (its own among
        them); None, the seed's: the K nearest, wherever they are. The default, 1, makes
        the K neighbours K takes': a walk's steps, or a performer's repetitions in takes of
        one style, otherwise fill each other's neighbourhoods, and the primitives become
        one take's or one style's. On the Bandai Namco takes and their repetitions it
        raised the share of primitive pairs that cross styles on all four streams (gestures
        0.53 -> 0.75, locomotion 0.38 -> 0.74, and 0.15 -> 0.31 and 0.08 -> 0.26 with four
        takes per style) and their label precision on all four (benchmarks/README.md,
        session 31). See :class:`SpatialIsomap`.

    Attributes
    ----------
    embedding_, graph_, dist_matrix_, eigenvalues_, residual_variance_, n_graph_components_, kept_neighbors_
        As in :class:`SpatialIsomap`.
    neighbors_ : ndarray (N, K)
    ctn_pairs_ : ndarray (P, 2)
        SCTN pairs (i < j).
    atn_pairs_ : ndarray (Q, 2)
    """

    def __init__(self, n_neighbors: int = 5, n_components: int = 15, c_ctn: float = 10.0, c_atn: float = 1.0,
                 accentuate: float | None = None, components: str = "link", landmarks: int | str | None = None,
                 random_state: int = 0, keep_neighbors: int = 0, max_neighbors_per_clip: int | None = 1):
        self.max_neighbors_per_clip = max_neighbors_per_clip
        self.n_neighbors = n_neighbors
        self.n_components = n_components
        self.c_ctn = c_ctn
        self.c_atn = c_atn
        self.accentuate = accentuate
        self.components = components
        self.landmarks = landmarks
        self.random_state = random_state
        self.keep_neighbors = keep_neighbors

    def fit(self, X, clips=None) -> SegmentedSTIsomap:
        """Fit on segments ``X (N, l*D)`` in temporal order; ``clips (N,)`` labels each
        segment's clip (consecutive segments of one clip are temporal neighbours)."""
        X = _check_points(X, self.n_neighbors, "segments")
        if self.c_ctn <= 0 or self.c_atn <= 0:
            raise DeriveError(f"c_ctn and c_atn must be positive, got {self.c_ctn}, {self.c_atn}")
        n = len(X)
        clips = _check_clips(clips, n)
        idx, dist = self._neighbors(X, clips)
        self.neighbors_ = idx
        atn = _atn_pairs(clips)
        self.atn_pairs_ = atn
        self.ctn_pairs_ = segmented_ctn(idx, clips)
        self.embedding_ = self._embed(self._graph(X, idx, dist, atn, self.ctn_pairs_), X, None)
        return self

    def _graph(self, X, idx, dist, atn, ctn) -> csr_matrix:
        n = len(X)
        rows = np.repeat(np.arange(n), idx.shape[1])
        cols = idx.ravel()
        w = dist.ravel().copy()
        if self.accentuate:
            special = set(map(tuple, np.sort(ctn, axis=1).tolist())) | set(map(tuple, atn.tolist()))
            plain = np.array([(min(a, b), max(a, b)) not in special for a, b in zip(rows, cols, strict=True)])
            w[plain] *= self.accentuate
        r = [rows, ctn[:, 0], atn[:, 0]]
        c = [cols, ctn[:, 1], atn[:, 1]]
        ww = [w, _pair_distances(X, ctn) / self.c_ctn, _pair_distances(X, atn) / self.c_atn]
        return symmetric_graph(n, np.concatenate(r), np.concatenate(c), np.concatenate(ww))


def _pair_distances(X: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Euclidean distances of the given row pairs, (P,)."""
    if len(pairs) == 0:
        return np.zeros(0)
    return np.linalg.norm(X[pairs[:, 0]] - X[pairs[:, 1]], axis=1)


def segmented_ctn(neighbors: np.ndarray, clips: np.ndarray) -> np.ndarray:
    """SCTN pairs: ``y in nbhd(x)`` and ``y+1 in nbhd(x+1)``, x+1 and y+1 in the same clips
    as x and y; symmetric, returned as sorted unique pairs (i < j)."""
    n = len(neighbors)
    nb = [set(row.tolist()) for row in neighbors]
    has_next = np.zeros(n, dtype=bool)
    has_next[:-1] = clips[1:] == clips[:-1]
    pairs = set()
    for x in range(n - 1):
        if not has_next[x]:
            continue
        for y in nb[x]:
            if y != x and y + 1 < n and has_next[y] and (y + 1) in nb[x + 1]:
                pairs.add((min(x, y), max(x, y)))
    return np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)


class ContinuousSTIsomap(_EmbeddingMixin):
    """Sequentially continuous spatio-temporal Isomap (seed 3.3.4), on frames.

    Parameters
    ----------
    n_neighbors : int
        K: spatial neighbours (by window distance).
    n_components : int
    window : int
        Half-width of the temporal window around each frame (frames; clamped at clip ends).
    eps_tv : int
        Temporal vicinity for trivial-match elimination (frames): a candidate counts only
        if it is the closest within ``|y - z| < eps_tv`` of itself, and never within the
        vicinity of the query frame.
    c_ctn, c_atn : float
        Distance divisors for CTN (KNTN) and adjacent-frame pairs.
    landmarks : int, "auto" or None
        Landmark MDS with this many MaxMin landmarks when there are more than
        ``exact_max`` frames ("auto": 5 sqrt(N), between 100 and 1000); None: always exact.
    exact_max : int
        Up to this many frames the exact N x N shortest paths and classical MDS are used.
    candidates : int
        Neighbours gathered per frame before trivial matches are removed.
    components : {"link", "separate"}
    random_state : int
        Seeds the first landmark and the residual-variance subsample.
    max_neighbors_per_clip : int or None
        At most this many of a frame's K spatial neighbours from one clip (its own among
        them), as in :class:`SegmentedSTIsomap`: with 1, the nearest frame of each of K
        takes. None (the seed's): the K nearest, which are mostly the frame's own take's
        next frames, so shortest paths run along each take.
    ctn_neighbors : int or None
        K nearest nontrivial neighbours (KNTN) linked per frame as CTNs, at distance /
        ``c_ctn``; None (the seed's): ``n_neighbors``; 0: no CTNs. With neighbours from K
        takes, those already link each frame to its matches in other takes, and CTNs on top
        pull it back to its own take's other cycles (benchmarks/README.md, session 32).

    Attributes
    ----------
    embedding_, graph_, eigenvalues_, residual_variance_, n_graph_components_
    dist_matrix_ : ndarray (N, N) or None (with landmarks)
    landmark_indices_ : ndarray (M,) or None
    landmark_distances_ : ndarray (M, N) or None
    ctn_pairs_ : ndarray (P, 2)
    """

    def __init__(self, n_neighbors: int = 5, n_components: int = 15, window: int = 5, eps_tv: int = 15,
                 c_ctn: float = 10.0, c_atn: float = 1.0, landmarks: int | str | None = "auto",
                 exact_max: int = 3000, candidates: int = 64, components: str = "link", random_state: int = 0,
                 max_neighbors_per_clip: int | None = 1, ctn_neighbors: int | None = 0):
        self.max_neighbors_per_clip = max_neighbors_per_clip
        self.ctn_neighbors = ctn_neighbors
        self.n_neighbors = n_neighbors
        self.n_components = n_components
        self.window = window
        self.eps_tv = eps_tv
        self.c_ctn = c_ctn
        self.c_atn = c_atn
        self.landmarks = landmarks
        self.exact_max = exact_max
        self.candidates = candidates
        self.components = components
        self.random_state = random_state

    def fit(self, X, clips=None) -> ContinuousSTIsomap:
        """Fit on frames ``X (N, D)`` in temporal order, ``clips (N,)`` labelling each frame's clip."""
        X = _check_points(X, self.n_neighbors, "frames")
        n = len(X)
        clips = _check_clips(clips, n)
        k_ctn = self.n_neighbors if self.ctn_neighbors is None else self.ctn_neighbors
        if not isinstance(k_ctn, (int, np.integer)) or k_ctn < 0:
            raise DeriveError(f"ctn_neighbors must be a count >= 0 or None, got {self.ctn_neighbors!r}")
        W = temporal_windows(X, clips, self.window)
        if self.max_neighbors_per_clip is not None:
            spatial, spatial_d = knn_per_clip(W, self.n_neighbors, clips, self.max_neighbors_per_clip)
        if self.max_neighbors_per_clip is None or k_ctn > 0:
            m = min(n - 1, max(self.candidates, self.n_neighbors + 1, k_ctn + 1))
            cand, cand_d = knn(W, m)
            if self.max_neighbors_per_clip is None:
                spatial, spatial_d = cand[:, : self.n_neighbors], cand_d[:, : self.n_neighbors]
        if k_ctn > 0:
            ctn, ctn_d = nontrivial_neighbors(cand, cand_d, clips, k_ctn, self.eps_tv)
        else:
            ctn, ctn_d = np.zeros((0, 2), dtype=np.int64), np.zeros(0)
        self.ctn_pairs_ = ctn
        atn = _atn_pairs(clips)
        atn_d = np.linalg.norm(W[atn[:, 0]] - W[atn[:, 1]], axis=1)
        rows = np.concatenate([np.repeat(np.arange(n), self.n_neighbors), ctn[:, 0], atn[:, 0]])
        cols = np.concatenate([spatial.ravel(), ctn[:, 1], atn[:, 1]])
        w = np.concatenate([spatial_d.ravel(), ctn_d / self.c_ctn, atn_d / self.c_atn])
        graph = symmetric_graph(n, rows, cols, w)
        self.embedding_ = self._embed(graph, W, None)
        return self


def temporal_windows(X: np.ndarray, clips: np.ndarray, half_width: int) -> np.ndarray:
    """Each frame's window ``[t - w, t + w]`` of frames (clamped within its clip), flattened:
    shape (N, (2w+1) D)."""
    n = len(X)
    starts = np.zeros(n, dtype=np.int64)
    ends = np.zeros(n, dtype=np.int64)
    bounds = np.flatnonzero(np.concatenate([[True], clips[1:] != clips[:-1], [True]]))
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        starts[a:b], ends[a:b] = a, b - 1
    offsets = np.arange(-half_width, half_width + 1)
    idx = np.clip(np.arange(n)[:, None] + offsets[None, :], starts[:, None], ends[:, None])
    return X[idx].reshape(n, -1)


def nontrivial_neighbors(cand: np.ndarray, cand_d: np.ndarray, clips: np.ndarray, k: int, eps_tv: int
                         ) -> tuple[np.ndarray, np.ndarray]:
    """K nearest nontrivial neighbours (KNTN) from sorted candidate lists.

    A candidate y of x is nontrivial when it is in another clip, or it lies outside x's
    temporal vicinity and no closer candidate lies within ``eps_tv`` frames of y in its clip
    (y is a local minimum of ``D(x, .)``; a z missing from the candidates is farther than y).

    Returns sorted unique pairs (i < j) and their distances.
    """
    pairs: dict[tuple[int, int], float] = {}
    for x in range(len(cand)):
        kept: list[int] = []
        for y, d in zip(cand[x], cand_d[x], strict=True):
            y = int(y)
            if clips[y] == clips[x] and abs(y - x) < eps_tv:
                continue
            if any(clips[z] == clips[y] and abs(z - y) < eps_tv for z in kept):
                continue  # a closer point of y's vicinity is already kept: y is trivial
            kept.append(y)
            key = (min(x, y), max(x, y))
            pairs[key] = min(pairs.get(key, np.inf), float(d))
            if len(kept) == k:
                break
    if not pairs:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
    keys = sorted(pairs)
    return np.array(keys, dtype=np.int64), np.array([pairs[p] for p in keys])


class PCAEmbedding(_ParamsMixin):
    """PCA (the linear baseline, seed 5.2.2.1): centred data projected on the top principal axes.

    It exposes what the Isomap estimators expose, where it has a meaning for a linear map: no
    neighbourhood graph (one component, nothing linked), no geodesic or landmark distances.

    Attributes
    ----------
    embedding_ : ndarray (N, n_components)
    components_ : ndarray (n_components, d)
    explained_variance_ : ndarray (n_components,)
    eigenvalues_ : ndarray (n_components,)
        The same as explained_variance_, for uniformity with the Isomaps.
    residual_variance_ : float
        ``1 - r^2`` between input and embedding distances (the Isomaps' measure, with
        Euclidean in place of geodesic distances).
    n_graph_components_ : int
        1; ``graph_component_labels_`` all 0, ``linked_edges_`` empty.
    dist_matrix_, landmark_indices_, landmark_distances_ : None
    """

    def __init__(self, n_components: int = 15):
        self.n_components = n_components

    def fit(self, X, clips=None) -> PCAEmbedding:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or len(X) < 2:
            raise DeriveError(f"PCA needs a 2-D array of at least 2 points, got shape {X.shape}")
        if not np.isfinite(X).all():
            raise DeriveError("points contain NaN or infinity")
        mean = X.mean(axis=0)
        U, S, Vt = np.linalg.svd(X - mean, full_matrices=False)
        k = min(self.n_components, len(S))
        Vt = _fix_signs(Vt[:k].T).T
        self.mean_ = mean
        self.components_ = Vt
        self.explained_variance_ = S[:k] ** 2 / max(len(X) - 1, 1)
        self.eigenvalues_ = self.explained_variance_
        Y = (X - mean) @ Vt.T
        if k < self.n_components:
            Y = np.hstack([Y, np.zeros((len(X), self.n_components - k))])
        self.embedding_ = Y
        self.n_graph_components_ = 1
        self.graph_component_labels_ = np.zeros(len(X), dtype=np.int64)
        self.linked_edges_ = []
        self.dist_matrix_ = self.landmark_indices_ = self.landmark_distances_ = None
        sub = np.arange(len(X)) if len(X) <= 1000 else np.sort(np.random.default_rng(0).choice(len(X), 1000,
                                                                                              replace=False))
        self.residual_variance_ = residual_variance(pairwise_distances(X[sub]), Y[sub])
        return self

    def fit_transform(self, X, clips=None) -> np.ndarray:
        return self.fit(X, clips).embedding_


def _estimator(method: str) -> type:
    estimators = {"st-isomap": SegmentedSTIsomap, "isomap": SpatialIsomap, "pca": PCAEmbedding,
                  "continuous-st-isomap": ContinuousSTIsomap}
    if method not in estimators:
        raise DeriveError(f"unknown embedding method {method!r} (known: {', '.join(estimators)})")
    return estimators[method]


def embed(method: str, X: np.ndarray, clips: Sequence | None = None, **params):
    """Fit the named method (``st-isomap``, ``isomap``, ``pca``, ``continuous-st-isomap``)."""
    return _estimator(method)(**params).fit(X, clips)


def embedding_options(method: str, options: dict) -> dict:
    """The entries of ``options`` that the named method's estimator takes (a workflow's
    embedding parameters hold every method's; each method reads its own)."""
    import inspect

    accepted = inspect.signature(_estimator(method)).parameters
    return {k: v for k, v in options.items() if k in accepted}
