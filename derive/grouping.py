"""Exemplar grouping and meta levels (Jenkins 2003, sections 4.3 and 4.5).

- :func:`sweep_and_prune`: clusters separable by axis-aligned gaps; the separation is
  ``c_sap`` x the diagonal of the embedding's bounding box (seed 0.01) or absolute.
- :class:`PrimitiveGrouping`: the primitives, by sweep-and-prune or (the default) complete
  linkage cut at a width read from the embedding's neighbourhoods (:func:`complete_linkage`).
- :func:`transition_model`: transition counts and probabilities between the groups of
  consecutive segments within clips, and initial-state probabilities from populations.
- :class:`MetaLevels`: segmented ST-Isomap applied again to the previous level's embedding
  with neighbourhoods restricted to one feature group (radius: the group's bounding-sphere
  radius), so every group is one CTN component and stays whole; strong transitions merge
  groups through ATN reduction. Iterated for m levels with convergence reported per level.
- :class:`TransitionCommunities`: meta levels as communities of primitives (Louvain
  modularity, Blondel et al. 2008) in the graph that counts how often a primitive's segments
  follow, or are nearest neighbours of, another's; each Louvain pass is one level. The
  product's default: it weighs how often two primitives meet, where the seed's shortest paths
  join them after a single transition.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .errors import DeriveError
from .isomap import (
    classical_mds,
    landmark_count,
    landmark_mds,
    link_components,
    maxmin_landmarks,
    pairwise_distances,
    symmetric_graph,
)


def sap_epsilon(Y: np.ndarray, c_sap: float = 0.01, eps: float | None = None) -> float:
    """The sweep-and-prune separation: ``eps`` if given, else ``c_sap`` x bounding-box diagonal."""
    if eps is not None:
        if eps <= 0:
            raise DeriveError(f"eps must be positive, got {eps}")
        return float(eps)
    diag = float(np.linalg.norm(Y.max(axis=0) - Y.min(axis=0))) if len(Y) else 0.0
    return c_sap * diag


# The scales choose_sap_scale tries: c_sap from 0.002 to 0.3 of the diagonal, log-spaced.
SAP_SCALES = tuple(float(c) for c in np.geomspace(0.002, 0.3, 40))


def choose_sap_scale(Y: np.ndarray, scales=SAP_SCALES, sample_size: int = 500, random_state: int = 0) -> float:
    """The sweep-and-prune scale read from the data: of the ``c_sap`` values in ``scales``,
    the one whose groups are best separated by the mean silhouette (Rousseeuw 1987) over
    the embedding, among groupings of at least two groups, at most half as many groups as
    points (a grouping mostly of singletons describes nothing) and no group holding more
    than half the points (nor does one that leaves most segments in one lump: where the
    embedding is one continuum, sweep-and-prune chains it into a giant group that scores a
    high silhouette against a few outliers). Ties go to the coarser scale. No labels and no
    group count are given.

    Parameters
    ----------
    Y : ndarray, shape (N, d)
    scales : sequence of float
    sample_size : int
        Points the silhouette is computed on (a seeded sample when there are more; the
        score is O(N^2)).
    random_state : int

    Returns
    -------
    float
        The chosen ``c_sap`` (the seed's 0.01 when no scale qualifies, e.g. N < 4).
    """
    from sklearn.metrics import silhouette_score

    Y = _check_embedding(Y)
    best, best_score = 0.01, -np.inf
    seen: set = set()
    labels = np.zeros(len(Y), dtype=np.int64)
    for c in sorted(scales, reverse=True):
        # Coarse to fine, each scale's groups cut from the previous scale's.
        labels = _refine(Y, _separation(Y, sap_epsilon(Y, c)), labels)
        n = int(labels.max()) + 1 if len(labels) else 0
        if n > len(Y) / 2:
            break  # a finer scale only cuts more
        if n < 2 or n in seen or np.bincount(labels).max() > len(Y) / 2:
            continue
        seen.add(n)
        try:
            score = float(silhouette_score(Y, labels, sample_size=min(sample_size, len(Y)),
                                           random_state=random_state))
        except ValueError:  # the sample caught a single group (one group holds nearly every point)
            continue
        if score > best_score + 1e-12:
            best, best_score = float(c), score
    return best


def resolve_c_sap(Y: np.ndarray, c_sap: float | str = "auto") -> float:
    """``c_sap`` as a number: ``"auto"`` (the default: no group count is assumed) is
    :func:`choose_sap_scale` on ``Y``; a number is used as given (the seed's 0.01)."""
    if isinstance(c_sap, str):
        if c_sap != "auto":
            raise DeriveError(f"c_sap must be a number or 'auto', got {c_sap!r}")
        return choose_sap_scale(Y)
    return float(c_sap)


def sweep_and_prune(Y: np.ndarray, eps: float) -> np.ndarray:
    """Sweep-and-prune clustering (seed 4.3).

    Every list of points is sorted along each axis in turn and cut wherever consecutive
    values differ by more than ``eps``; the axes are swept again over the resulting lists
    until no list splits. Labels are numbered by first appearance (in point order, i.e. time).

    Parameters
    ----------
    Y : ndarray, shape (N, d)
    eps : float
        Separation distance (embedding units).

    Returns
    -------
    labels : ndarray of int, shape (N,)

    A degenerate embedding (all points coincident, as for motionless input, where the
    relative ``eps`` is 0) is one group: gaps at round-off level never split.
    """
    Y = _check_embedding(Y)
    return _refine(Y, _separation(Y, eps), np.zeros(len(Y), dtype=np.int64))


def _check_embedding(Y: np.ndarray) -> np.ndarray:
    Y = np.asarray(Y, dtype=np.float64)
    if Y.ndim != 2:
        raise DeriveError(f"embedding must be 2-D, got shape {Y.shape}")
    if not np.isfinite(Y).all():
        raise DeriveError("embedding contains NaN or infinity")
    return Y


def _separation(Y: np.ndarray, eps: float) -> float:
    """``eps`` floored at round-off level of the embedding's scale."""
    scale = float(np.abs(Y).max()) if Y.size else 0.0
    return max(float(eps), 1e-9 * max(scale, 1e-300), 1e-12)


def _refine(Y: np.ndarray, eps: float, labels: np.ndarray) -> np.ndarray:
    """Sweep-and-prune starting from the partition ``labels`` (N,): every list is cut along
    each axis at gaps over ``eps`` until none splits; renumbered by first appearance.

    All lists are swept at once (one sort by list, then value, per axis). A cut at some
    ``eps`` is a cut at every smaller one (a gap between two points of a list stays a gap in
    any part of it holding both sides), so the result is a refinement of any partition
    sweep-and-prune made at a larger ``eps``, and starting from one gives the same groups
    as starting from all points.
    """
    labels = np.asarray(labels, dtype=np.int64).copy()
    n, d = Y.shape
    if n < 2:
        return np.zeros(n, dtype=np.int64)
    unchanged = 0
    axis = 0
    while unchanged < d:
        order = np.lexsort((Y[:, axis], labels))
        same = labels[order][1:] == labels[order][:-1]
        cut = same & (np.diff(Y[order, axis]) > eps)
        if cut.any():
            labels[order] = np.concatenate([[0], np.cumsum(~same | cut)])
            unchanged = 0
        else:
            unchanged += 1
        axis = (axis + 1) % d
    return _first_appearance(labels)


def neighbourhood_diameter(Y: np.ndarray, n_neighbors: int = 5) -> float:
    """The mean distance from a point of ``Y (N, d)`` to its ``n_neighbors``-th nearest other
    point: how far one neighbourhood of the embedding's graph reaches (its K, seed 5)."""
    from scipy.spatial import cKDTree

    Y = _check_embedding(Y)
    if n_neighbors < 1:
        raise DeriveError(f"n_neighbors must be at least 1, got {n_neighbors}")
    if len(Y) < 2:
        return 0.0
    k = min(int(n_neighbors), len(Y) - 1)
    dist, _ = cKDTree(Y).query(Y, k=k + 1)
    return float(dist[:, k].mean())


GROUPING_METHODS = ("complete-linkage", "sweep-and-prune")

# Complete linkage holds all N(N-1)/2 distances: 20,000 segments took 33 s and 3.2 GB here,
# 30,000 would take about 7 GB. Beyond that say so rather than exhaust the machine.
COMPLETE_LINKAGE_MAX_POINTS = 30_000


def complete_linkage_tree(Y: np.ndarray) -> np.ndarray:
    """scipy's complete-linkage tree of ``Y (N, d)``, N >= 2 (its (N - 1, 4) merge table),
    refused past :data:`COMPLETE_LINKAGE_MAX_POINTS` points rather than exhausting memory."""
    from scipy.cluster.hierarchy import linkage

    Y = _check_embedding(Y)
    if len(Y) > COMPLETE_LINKAGE_MAX_POINTS:
        need = len(Y) * (len(Y) - 1) / 2 * 8 / 2**30
        raise DeriveError(f"complete linkage of {len(Y)} segments needs {need:.0f} GiB of pairwise distances "
                          f"(at most {COMPLETE_LINKAGE_MAX_POINTS} segments); group them with method "
                          "sweep-and-prune, whose memory is linear, or derive on fewer takes")
    return linkage(Y, method="complete")


def complete_linkage(Y: np.ndarray, diameter: float, attach_singletons: bool = True) -> np.ndarray:
    """Groups of ``Y (N, d)`` no wider than ``diameter``: complete-linkage agglomeration
    (scipy's hierarchy) cut where the farthest pair of a merged group would exceed it.

    With ``attach_singletons``, a point left alone whose nearest point lies within
    ``diameter`` then joins that point's group: complete linkage keeps a point out of a
    group when any member is too far, even where its nearest neighbour is close (so such a
    group may reach up to twice the diameter through its attached points). Labels are
    numbered by first appearance. Memory is O(N^2) (the condensed distances).
    """
    from scipy.cluster.hierarchy import fcluster
    from scipy.spatial import cKDTree

    Y = _check_embedding(Y)
    if not diameter > 0:
        raise DeriveError(f"diameter must be positive, got {diameter}")
    if len(Y) < 2:
        return np.zeros(len(Y), dtype=np.int64)
    labels = fcluster(complete_linkage_tree(Y), float(diameter), criterion="distance")
    if attach_singletons:
        sizes = np.bincount(labels)
        lone = np.flatnonzero(sizes[labels] == 1)
        if len(lone):
            dist, nearest = cKDTree(Y).query(Y[lone], k=2)
            # Decided from the grouping before any attachment, so the order does not matter.
            joins = dist[:, 1] <= diameter
            labels[lone[joins]] = labels[nearest[joins, 1]]
    return _first_appearance(labels)


class PrimitiveGrouping:
    """Primitives: groups of the embedded segments (seed 4.3).

    ``sweep-and-prune`` is the seed's: lists cut at axis-aligned gaps wider than ``c_sap`` x
    the bounding box's diagonal. A gap is a link, so it chains: a run of segments each near
    the next becomes one group however far its ends lie apart (on ../shared/data's Bandai
    Namco gestures one primitive held 49 of the 312 segments, of all four labels). ``complete-linkage``
    (the default) bounds a group's width instead: no two of its segments lie farther apart
    than ``max_diameter``, read by default from the embedding itself as the mean distance
    from a segment to its ``diameter_neighbors``-th nearest (the embedding's K): a primitive
    spans what one neighbourhood of the graph spans. No group count is given either way.

    Parameters
    ----------
    method : str
        ``complete-linkage`` or ``sweep-and-prune``.
    c_sap : float or "auto"
        ``sweep-and-prune``: the separation as a fraction of the bounding-box diagonal (seed
        0.01); ``auto`` reads it with :func:`choose_sap_scale`.
    eps : float or None
        ``sweep-and-prune``: an absolute separation instead.
    max_diameter : float or "auto"
        ``complete-linkage``: the widest a group may be, as a fraction of the bounding-box
        diagonal; ``auto``: :func:`neighbourhood_diameter`.
    diameter_neighbors : int
        The K of :func:`neighbourhood_diameter`.
    attach_singletons : bool
        ``complete-linkage``: a segment left alone joins the group of its nearest segment
        when that lies within the diameter (:func:`complete_linkage`).

    Attributes
    ----------
    labels_ : ndarray of int, shape (N,)
    scale_ : float
        What cut the groups, in embedding units (the separation or the diameter).
    c_sap_ : float or None
        ``sweep-and-prune``: the fraction used (None when ``eps`` was given).
    diameter_ : float or None
        ``complete-linkage``: the diameter as a fraction of the diagonal.
    """

    def __init__(self, method: str = "complete-linkage", c_sap: float | str = "auto", eps: float | None = None,
                 max_diameter: float | str = "auto", diameter_neighbors: int = 5, attach_singletons: bool = True):
        self.method = method
        self.attach_singletons = attach_singletons
        self.c_sap = c_sap
        self.eps = eps
        self.max_diameter = max_diameter
        self.diameter_neighbors = diameter_neighbors

    def check_parameters(self) -> None:
        """Raise :class:`DeriveError` for parameters no data could make work (before any is
        given: a workflow checks them when it is loaded)."""
        if self.method not in GROUPING_METHODS:
            raise DeriveError(f"unknown grouping method {self.method!r} ({', '.join(GROUPING_METHODS)})")
        # A scale of the other method would be silently ignored: say so instead.
        if self.method == "complete-linkage" and (self.c_sap != "auto" or self.eps is not None):
            raise DeriveError(f"c_sap / eps ({self.c_sap!r}, {self.eps!r}) set the sweep-and-prune scale; with "
                              "method complete-linkage set max_diameter, or set method sweep-and-prune")
        if self.method == "sweep-and-prune" and self.max_diameter != "auto":
            raise DeriveError(f"max_diameter ({self.max_diameter!r}) is complete linkage's; with method "
                              "sweep-and-prune set c_sap or eps, or set method complete-linkage")
        if isinstance(self.max_diameter, str) and self.max_diameter != "auto":
            raise DeriveError(f"max_diameter must be a number or 'auto', got {self.max_diameter!r}")
        if not isinstance(self.max_diameter, str) and not self.max_diameter > 0:
            raise DeriveError(f"max_diameter must be positive, got {self.max_diameter}")
        if self.diameter_neighbors < 1:
            raise DeriveError(f"diameter_neighbors must be at least 1, got {self.diameter_neighbors}")

    def fit(self, Y: np.ndarray) -> PrimitiveGrouping:
        """Group the embedded segments ``Y (N, d)``."""
        Y = _check_embedding(Y)
        self.check_parameters()
        self.c_sap_ = self.diameter_ = None
        if self.method == "sweep-and-prune":
            self.c_sap_ = resolve_c_sap(Y, self.c_sap) if self.eps is None else None
            self.scale_ = sap_epsilon(Y, self.c_sap_ or 0.01, self.eps)
            self.labels_ = sweep_and_prune(Y, self.scale_)
            return self
        diag = float(np.linalg.norm(Y.max(axis=0) - Y.min(axis=0))) if len(Y) else 0.0
        if isinstance(self.max_diameter, str):
            self.scale_ = neighbourhood_diameter(Y, self.diameter_neighbors)
        else:
            self.scale_ = float(self.max_diameter) * diag
        self.diameter_ = self.scale_ / diag if diag > 0 else 0.0
        # A degenerate embedding (all points coincident) is one group, as for sweep-and-prune.
        self.labels_ = (complete_linkage(Y, max(self.scale_, _separation(Y, 0.0)), self.attach_singletons) if len(Y) > 1
                        else np.zeros(len(Y), dtype=np.int64))
        return self


@dataclass
class TransitionModel:
    """Group transitions (an HMM without observations, seed 4.3).

    Attributes
    ----------
    counts : ndarray (G, G)
        ``counts[a, b]``: consecutive segments (same clip) going from group a to group b.
    probabilities : ndarray (G, G)
        Row-normalized counts (a row with no outgoing transition is all zeros).
    initial : ndarray (G,)
        Group populations over the total.
    """

    counts: np.ndarray
    probabilities: np.ndarray
    initial: np.ndarray


def transition_model(labels: np.ndarray, clips: np.ndarray, n_groups: int | None = None) -> TransitionModel:
    """Transition counts and probabilities between consecutive segments' groups within clips."""
    labels = np.asarray(labels)
    clips = np.asarray(clips)
    g = int(n_groups if n_groups is not None else (labels.max() + 1 if len(labels) else 0))
    counts = np.zeros((g, g), dtype=np.int64)
    same = clips[1:] == clips[:-1]
    np.add.at(counts, (labels[:-1][same], labels[1:][same]), 1)
    rows = counts.sum(axis=1, keepdims=True)
    probs = np.divide(counts, rows, out=np.zeros((g, g)), where=rows > 0)
    initial = np.bincount(labels, minlength=g) / max(len(labels), 1)
    return TransitionModel(counts, probs, initial)


def group_radii(Y: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Radius of each group's bounding sphere (about its centroid; an upper bound of the
    minimal sphere, which is what the seed's neighbourhood radius needs)."""
    radii = np.zeros(labels.max() + 1)
    for g in range(len(radii)):
        pts = Y[labels == g]
        radii[g] = np.linalg.norm(pts - pts.mean(axis=0), axis=1).max() if len(pts) else 0.0
    return radii


def merge_to_lower(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Keep lower-level groups whole: each lower group joins the upper group most of its
    members fell into. Returns relabelled upper labels (numbered by first appearance)."""
    out = np.empty_like(upper)
    for g in np.unique(lower):
        members = lower == g
        out[members] = np.bincount(upper[members]).argmax()
    return _first_appearance(out)


@dataclass
class LevelResult:
    """One meta level: its embedding, groups and whether assignments stopped changing."""

    level: int
    embedding: np.ndarray
    labels: np.ndarray
    n_groups: int
    converged: bool
    eps: float
    eigenvalues: np.ndarray


class MetaLevels:
    """Meta-level behaviours by iterated segmented ST-Isomap (seed 4.5, 5.2.2.3).

    Parameters
    ----------
    n_levels : int
        How many meta levels to compute above the primitive level (m - 1).
    n_components : int
        Embedding dimensions of each meta level (seed: 5).
    c_ctn : float
        Divisor for the within-group neighbourhood distances (seed: 30).
    c_atn : float
        Divisor for adjacent temporal neighbours (seed: 500).
    c_sap : float or "auto"
        Sweep-and-prune separation as a fraction of the bounding-box diagonal; ``auto``
        reads it from each level's embedding (:func:`choose_sap_scale`).
    eps : float, optional
        An absolute separation instead.
    stop_when_converged : bool
        Stop at the first level whose assignments equal the previous level's.
    landmarks : int, "auto" or None
        Above ``exact_max`` segments, Landmark MDS from this many MaxMin landmarks ("auto":
        5 sqrt(N), between 100 and 1000) instead of all-pairs shortest paths: the graph's
        within-group neighbourhoods are dense, and exact paths over 1,394 Bandai segments
        took 11.8 s against 1.7 s with 186 landmarks (level partitions agree with the exact
        ones at ARI 0.93-0.95; top-level ARI against the activity labels 0.205 vs 0.223).
        None: exact.
    exact_max : int
        Up to this many segments the exact shortest paths and classical MDS are used.

    Attributes
    ----------
    levels_ : list of LevelResult
    converged_ : bool
    """

    def __init__(self, n_levels: int = 3, n_components: int = 5, c_ctn: float = 30.0, c_atn: float = 500.0,
                 c_sap: float | str = 0.01, eps: float | None = None, stop_when_converged: bool = True,
                 landmarks: int | str | None = "auto", exact_max: int = 1000):
        self.n_levels = n_levels
        self.n_components = n_components
        self.c_ctn = c_ctn
        self.c_atn = c_atn
        self.c_sap = c_sap
        self.eps = eps
        self.stop_when_converged = stop_when_converged
        self.landmarks = landmarks
        self.exact_max = exact_max

    def fit(self, Y: np.ndarray, labels: np.ndarray, clips: np.ndarray) -> MetaLevels:
        """Start from the primitive level's embedding ``Y (N, d)`` and groups ``labels``."""
        Y = np.asarray(Y, dtype=np.float64)
        labels = np.asarray(labels)
        clips = np.asarray(clips)
        if len(Y) != len(labels) or len(Y) != len(clips):
            raise DeriveError("embedding, labels and clips must have one entry per segment")
        self.levels_ = []
        self.converged_ = False
        current_y, current = Y, labels
        for level in range(2, self.n_levels + 2):
            new_y, w = self._embed_level(current_y, current, clips)
            eps = sap_epsilon(new_y, resolve_c_sap(new_y, self.c_sap) if self.eps is None else 0.01, self.eps)
            raw = sweep_and_prune(new_y, eps)
            merged = merge_to_lower(current, raw)
            converged = _same_partition(merged, current)
            self.levels_.append(LevelResult(level, new_y, merged, int(merged.max() + 1), converged, eps, w))
            current_y, current = new_y, merged
            if converged:
                self.converged_ = True
                if self.stop_when_converged:
                    break
        return self

    def _embed_level(self, Y: np.ndarray, labels: np.ndarray, clips: np.ndarray):
        n = len(Y)
        D = pairwise_distances(Y)
        radii = group_radii(Y, labels)
        same_group = labels[:, None] == labels[None, :]
        within = same_group & (radii[labels][:, None] + 1e-12 >= D)
        np.fill_diagonal(within, False)
        r, c = np.nonzero(within)
        same = clips[1:] == clips[:-1]
        ai = np.flatnonzero(same)
        rows = np.concatenate([r, ai])
        cols = np.concatenate([c, ai + 1])
        w = np.concatenate([D[r, c] / self.c_ctn, D[ai, ai + 1] / self.c_atn])
        graph = symmetric_graph(n, rows, cols, w)
        graph, self.n_graph_components_, _ = link_components(graph, D=D)
        k = min(self.n_components, n - 1)
        if self.landmarks is not None and n > self.exact_max:
            chosen, distances = maxmin_landmarks(graph, landmark_count(n, self.landmarks))
            return landmark_mds(distances, chosen, k)
        return classical_mds(dijkstra(graph, directed=False), k)


def modularity(W, labels: np.ndarray, resolution: float = 1.0) -> float:
    """Newman's modularity of a partition of a weighted undirected graph.

    Parameters
    ----------
    W : ndarray or sparse matrix, shape (n, n)
        Symmetric non-negative weights; a self-loop's weight sits once on the diagonal, an
        edge's in both ``W[i, j]`` and ``W[j, i]``.
    labels : ndarray of int, shape (n,)
    resolution : float
        gamma of Reichardt and Bornholdt: above 1 favours smaller communities.

    Returns
    -------
    float
        ``sum_c (w_in(c) / 2m - gamma (d(c) / 2m)^2)``; 0 for a graph without edges.
    """
    W = csr_matrix(W)
    labels = np.asarray(labels)
    two_m = float(W.sum())
    if two_m == 0:
        return 0.0
    degree = np.asarray(W.sum(axis=1)).ravel()
    coo = W.tocoo()
    inside = float(coo.data[labels[coo.row] == labels[coo.col]].sum())
    d_c = np.bincount(labels, weights=degree)
    return inside / two_m - resolution * float((d_c / two_m) @ (d_c / two_m))


def louvain(W, resolution: float = 1.0, max_passes: int | None = None) -> list[np.ndarray]:
    """Louvain community detection (Blondel, Guillaume, Lambiotte, Lefebvre 2008): local
    moves of single nodes while modularity rises, then the communities become the nodes of
    the next pass.

    Deterministic: nodes are visited in index order and ties keep a node where it is.

    Parameters
    ----------
    W : ndarray or sparse matrix, shape (n, n)
        As :func:`modularity`.
    resolution : float
    max_passes : int, optional

    Returns
    -------
    list of ndarray of int, shape (n,) each
        The partition of the original nodes after each pass that merged something, coarsest
        last (empty if no move raises modularity). Communities are numbered by their
        smallest node.
    """
    A = csr_matrix(W, dtype=np.float64)
    if A.shape[0] != A.shape[1]:
        raise DeriveError(f"louvain needs a square weight matrix, got {A.shape}")
    if A.nnz and (A.data < 0).any():
        raise DeriveError("louvain needs non-negative weights")
    if abs(A - A.T).sum() > 1e-9 * max(A.sum(), 1.0):
        raise DeriveError("louvain needs a symmetric weight matrix")
    node_of = np.arange(A.shape[0])
    passes = []
    while max_passes is None or len(passes) < max_passes:
        community = _local_moves(A, resolution)
        n_comm = int(community.max()) + 1 if len(community) else 0
        if n_comm == A.shape[0]:
            break
        node_of = community[node_of]
        passes.append(node_of.copy())
        A = _aggregate(A, community)
    return passes


def _local_moves(A: csr_matrix, resolution: float) -> np.ndarray:
    n = A.shape[0]
    degree = np.asarray(A.sum(axis=1)).ravel()
    two_m = float(degree.sum())
    community = np.arange(n)
    if two_m == 0:
        return community
    total = degree.copy()  # degree sum of each community
    moved = True
    while moved:
        moved = False
        for i in range(n):
            lo, hi = A.indptr[i], A.indptr[i + 1]
            nbrs, w = A.indices[lo:hi], A.data[lo:hi]
            off = nbrs != i
            nbrs, w = nbrs[off], w[off]
            own = community[i]
            total[own] -= degree[i]
            candidates, inv = np.unique(np.append(community[nbrs], own), return_inverse=True)
            w_to = np.bincount(inv, weights=np.append(w, 0.0), minlength=len(candidates))
            gain = w_to - resolution * total[candidates] * degree[i] / two_m
            stay = gain[np.searchsorted(candidates, own)]
            best = int(np.argmax(gain))
            if gain[best] > stay + 1e-12 and candidates[best] != own:
                community[i] = candidates[best]
                moved = True
            total[community[i]] += degree[i]
    _, community = np.unique(community, return_inverse=True)
    return community


def nearest_in_other_groups(neighbors: np.ndarray, labels: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Each segment's ``k`` nearest segments that belong to another group.

    Parameters
    ----------
    neighbors : ndarray of int, shape (N, M)
        Every segment's nearest segments, nearest first (self excluded), e.g. from
        :func:`pdbv.derive.isomap.knn`.
    labels : ndarray of int, shape (N,)
    k : int

    Returns
    -------
    rows, cols : ndarray of int
        Segment pairs; a segment whose M neighbours hold fewer than ``k`` of other groups
        gives those it has.
    """
    neighbors = np.asarray(neighbors)
    labels = np.asarray(labels)
    if neighbors.ndim != 2 or len(neighbors) != len(labels):
        raise DeriveError(f"neighbors must be (segments, M) for {len(labels)} segments, got {neighbors.shape}")
    if neighbors.size and (neighbors.min() < 0 or neighbors.max() >= len(labels)):
        raise DeriveError("neighbors name segments that do not exist")
    other = labels[neighbors] != labels[:, None]
    chosen = other & (np.cumsum(other, axis=1) <= k)
    rows, slots = np.nonzero(chosen)
    return rows, neighbors[rows, slots]


@dataclass
class CommunityLevel:
    """One meta level of :class:`TransitionCommunities`."""

    level: int
    labels: np.ndarray
    n_groups: int
    converged: bool
    modularity: float


class TransitionCommunities:
    """Meta-level behaviours as communities of primitives that meet often.

    The graph's nodes are the primitives; an edge counts how often a segment of one is
    followed within a clip by a segment of the other (self-transitions included: a
    primitive that repeats holds together), plus how often a segment of one has a segment
    of the other among its ``n_neighbors`` nearest segments of other primitives (in the
    features the segments were compared by). Both counts are in segments, so neither needs
    a weight. Louvain modularity groups the nodes, no group count given; each Louvain pass
    is one level, so every level keeps the one below it whole.

    The seed's meta levels (:class:`MetaLevels`) instead re-embed with shortest paths, where
    one transition between two primitives joins them as closely as a hundred: on takes that
    chain every primitive to the next (the bundled CMU 131 walks), every scale merges all or
    nothing. Held out by nothing (meta levels are scored on the whole dataset against its
    activity labels, which they never see), on ../shared/data's Bandai Namco takes the top
    level's ARI is 0.56 against the seed's 0.39 on the gestures and 0.37 against 0.26 on the
    locomotion, over sweep-and-prune's primitives (over the default complete-linkage ones:
    0.58 and 0.39; benchmarks/README.md).

    Parameters
    ----------
    n_levels : int
        At most this many levels above the primitives.
    n_neighbors : int
        Nearest segments of other primitives each segment links to (the embedding's K,
        seed 5).
    resolution : float
        Modularity resolution (1: Newman's modularity; larger favours smaller behaviours).

    Attributes
    ----------
    graph_ : scipy.sparse.csr_matrix, shape (G, G)
        Primitive-to-primitive weights (symmetric; segments).
    levels_ : list of CommunityLevel
        Per level, labels of every segment (N,), numbered by first appearance.
    converged_ : bool
        Whether the hierarchy stopped by itself (a further pass would merge nothing).
    """

    def __init__(self, n_levels: int = 3, n_neighbors: int = 5, resolution: float = 1.0):
        self.n_levels = n_levels
        self.n_neighbors = n_neighbors
        self.resolution = resolution

    def fit(self, labels: np.ndarray, clips: np.ndarray, neighbors: np.ndarray) -> TransitionCommunities:
        """Group the primitives ``labels (N,)`` of segments in time order within ``clips (N,)``,
        with ``neighbors (N, M)``: every segment's nearest segments, nearest first."""
        labels = np.asarray(labels)
        clips = np.asarray(clips)
        if len(labels) != len(clips):
            raise DeriveError("labels and clips must have one entry per segment")
        if self.n_levels < 1 or self.n_neighbors < 0 or not self.resolution > 0:
            raise DeriveError(f"TransitionCommunities needs n_levels >= 1, n_neighbors >= 0 and resolution > 0, got "
                              f"{self.n_levels}, {self.n_neighbors}, {self.resolution}")
        g = int(labels.max()) + 1 if len(labels) else 0
        counts = transition_model(labels, clips, g).counts.astype(np.float64)
        rows, cols = nearest_in_other_groups(neighbors, labels, self.n_neighbors)
        near = csr_matrix((np.ones(len(rows)), (labels[rows], labels[cols])), shape=(g, g))
        graph = csr_matrix(counts) + near
        self.graph_ = (graph + graph.T).tocsr()
        passes = louvain(self.graph_, self.resolution, self.n_levels)
        self.converged_ = len(passes) < self.n_levels or not louvain(
            _aggregate(self.graph_, passes[-1]), self.resolution, 1)
        self.levels_ = []
        for k, community in enumerate(passes):
            seg = _first_appearance(community[labels])
            self.levels_.append(CommunityLevel(k + 2, seg, int(seg.max()) + 1, self.converged_ and k == len(passes) - 1,
                                               modularity(self.graph_, community, self.resolution)))
        return self


def _aggregate(W: csr_matrix, community: np.ndarray) -> csr_matrix:
    n = W.shape[0]
    P = csr_matrix((np.ones(n), (np.arange(n), community)), shape=(n, int(community.max()) + 1))
    return (P.T @ W @ P).tocsr()


def _first_appearance(labels: np.ndarray) -> np.ndarray:
    """Labels renumbered 0, 1, ... in the order they first appear."""
    _, first, inverse = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    return rank[inverse.ravel()]


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two labelings describe the same partition (label names aside)."""
    pairs = set(zip(a.tolist(), b.tolist(), strict=True))
    return len(pairs) == len(set(a.tolist())) == len(set(b.tolist()))


def weighted_purity(labels: np.ndarray, truth: np.ndarray) -> float:
    """Share of points whose group's majority label is their own label."""
    labels = np.asarray(labels)
    truth = np.asarray(truth)
    total = 0
    for g in np.unique(labels):
        _, counts = np.unique(truth[labels == g], return_counts=True)
        total += counts.max()
    return total / max(len(labels), 1)


def adjusted_rand_index(a: np.ndarray, b: np.ndarray) -> float:
    """Adjusted Rand index of two labelings (Hubert and Arabie)."""
    from scipy.special import comb

    _, ai = np.unique(a, return_inverse=True)
    _, bi = np.unique(b, return_inverse=True)
    table = np.zeros((ai.max() + 1, bi.max() + 1), dtype=np.int64)
    np.add.at(table, (ai, bi), 1)
    sum_comb = comb(table, 2).sum()
    rows = comb(table.sum(axis=1), 2).sum()
    cols = comb(table.sum(axis=0), 2).sum()
    total = comb(len(a), 2)
    expected = rows * cols / total if total else 0.0
    maximum = 0.5 * (rows + cols)
    if maximum == expected:
        return 1.0
    return float((sum_comb - expected) / (maximum - expected))
