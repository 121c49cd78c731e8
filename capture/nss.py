"""Nonlinear spherical shells (the seed's App. A.1.2): a volume's skeleton curve, model-free.

1. The volume's points (voxel centres, thinned to at most ``max_points`` by averaging them
   in cubic cells) become a k-nearest-neighbour graph; its largest connected component is
   kept (islands of noise voxels would become false limbs). Isomap (derive.isomap, 3
   dimensions, Landmark MDS by default) maps them to the pose-invariant intrinsic space: a
   "Da Vinci" posture, limbs stretched away from the origin.
2. Concentric shells about the intrinsic mean (``n_shells``, seed default 25) partition the
   points; sweep-and-prune (derive.grouping) clusters each shell with the separation tied to
   the shell width (a limb's cross-section shrinks about 10x in the intrinsic space, so a
   separation tied to the point spacing shatters the shells). A departure from the seed: a
   cluster whose points the volume's graph does not join inside the shell is split (a fist
   passing beside the other arm is near it in the intrinsic space as well, one empty voxel
   away in the volume).
3. Each cluster is a principal-curve point; a cluster is linked to the cluster of the next
   inner shell it shares the most graph edges with (the nearest one when it shares none),
   which makes a tree: the root at the centre, branching nodes, leaves at the extremities.
4. Back in Euclidean space each node is the mean of its cluster's own volume points (the
   seed used Shepard interpolation; a cluster's points are already where the curve passes).
   A leaf is placed at the mean of its cluster's outer half (in intrinsic radius), which is
   nearer the extremity than the whole cluster's mean.

Refinement, as the seed: the innermost shells that hold a single cluster are merged into
one root; branches from an indicator node to a leaf shorter than ``min_branch_shells``
shells are noise (their points go to the node they hang from); two branching nodes on
adjacent shells, one the other's parent, are one branching node.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import CaptureError


@dataclass
class SkeletonCurve:
    """A tree of skeleton points.

    Attributes
    ----------
    points : ndarray (M, 3)
        Euclidean positions, metres.
    intrinsic : ndarray (M, 3)
        The same nodes in the intrinsic (Isomap) space.
    parents : ndarray (M,) int
        Parent node, -1 for the root (node 0).
    shells : ndarray (M,) int
        The shell each node's cluster lies in (the root: the outermost merged shell).
    sizes : ndarray (M,) int
        Volume points per node.
    point_nodes : ndarray (N,) int
        The node each (thinned) volume point of the fit belongs to, -1 for none; empty for a
        curve read back from its table.
    """

    points: np.ndarray
    intrinsic: np.ndarray
    parents: np.ndarray
    shells: np.ndarray
    sizes: np.ndarray
    point_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    @property
    def children(self) -> list[list[int]]:
        out: list[list[int]] = [[] for _ in range(len(self.parents))]
        for i, p in enumerate(self.parents):
            if p >= 0:
                out[p].append(i)
        return out

    def kinds(self) -> list[str]:
        """``root``, ``branch`` (two or more children), ``leaf`` or ``inner``, per node."""
        ch = self.children
        return ["root" if p < 0 else "leaf" if not c else "branch" if len(c) > 1 else "inner"
                for p, c in zip(self.parents, ch, strict=True)]

    @property
    def leaves(self) -> np.ndarray:
        return np.array([i for i, k in enumerate(self.kinds()) if k == "leaf"], dtype=int)

    def branches(self) -> list[list[int]]:
        """Node paths from an indicator node (root or branching) down to the next indicator
        node or leaf, both ends included."""
        kinds, ch = self.kinds(), self.children
        out = []
        for start, kind in enumerate(kinds):
            if kind not in ("root", "branch"):
                continue
            for c in ch[start]:
                path = [start, c]
                while kinds[path[-1]] == "inner":
                    path.append(ch[path[-1]][0])
                out.append(path)
        return out

    def to_table(self, frame: int = 0, time: float = 0.0):
        """One row per node (frame, time, node, parent, kind, shell, size, x, y, z, ix, iy, iz)."""
        import pyarrow as pa

        kinds = self.kinds()
        return pa.table({
            "frame": np.full(len(self.parents), frame, dtype=np.int64),
            "time": np.full(len(self.parents), float(time)), "node": np.arange(len(self.parents)),
            "parent": self.parents.astype(np.int64), "kind": kinds, "shell": self.shells.astype(np.int64),
            "size": self.sizes.astype(np.int64),
            **{a: self.points[:, i] for i, a in enumerate("xyz")},
            **{f"i{a}": self.intrinsic[:, i] for i, a in enumerate("xyz")}})

    @classmethod
    def from_table(cls, table) -> SkeletonCurve:
        """The inverse of :meth:`to_table` for one frame's rows."""
        d = table.to_pydict() if hasattr(table, "to_pydict") else table
        pts = np.stack([np.asarray(d[a], float) for a in "xyz"], axis=1)
        intr = np.stack([np.asarray(d[f"i{a}"], float) for a in "xyz"], axis=1)
        return cls(pts, intr, np.asarray(d["parent"], int), np.asarray(d["shell"], int), np.asarray(d["size"], int))


def thin_points(points: np.ndarray, max_points: int, cell: float | None = None
                ) -> tuple[np.ndarray, np.ndarray, float]:
    """At most ``max_points`` points: means of the points in cubic cells of a grid, the cell
    growing until few enough are left. Returns the thinned points, the integer cell of each
    (M, 3) and the cell size; voxel centres thinned by their own voxel size stay as they are."""
    points = np.asarray(points, dtype=np.float64)
    lo = points.min(axis=0)
    cell = float(cell) if cell else _spacing(points)
    while True:
        keys = np.floor((points - lo) / cell + 0.5).astype(np.int64)
        # One integer per cell, ordered as the rows (x, then y, then z): np.unique over rows
        # sorts them the same way at many times the cost.
        span = keys.max(axis=0) + 1
        flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
        _, first, inverse, counts = np.unique(flat, return_index=True, return_inverse=True, return_counts=True)
        cells = keys[first]
        if len(counts) <= max_points:
            sums = np.zeros((len(counts), 3))
            np.add.at(sums, inverse, points)
            return sums / counts[:, None], cells, cell
        cell *= 1.26  # 2 ** (1/3): the count roughly halves every third step


def _spacing(points: np.ndarray) -> float:
    """The grid step of voxel centres (the smallest gap between distinct coordinates)."""
    gaps = []
    for a in range(3):
        v = np.unique(np.round(points[:, a], 9))
        d = np.diff(v)
        if d.size:
            gaps.append(d[d > 1e-9].min() if (d > 1e-9).any() else np.inf)
    step = min(gaps) if gaps else np.inf
    return float(step) if np.isfinite(step) else max(float(np.ptp(points, axis=0).max()) / 256.0, 1e-9)


def cell_graph(cells: np.ndarray, points: np.ndarray):
    """The 26-neighbour adjacency of occupied grid cells (M, 3), weighted by the Euclidean
    distance of their points: limbs one empty cell apart are not joined, as k-NN would."""
    from scipy.sparse import coo_matrix

    cells = np.asarray(cells, dtype=np.int64)
    span = cells.max(axis=0) + 3
    code = ((cells[:, 0] + 1) * span[1] + cells[:, 1] + 1) * span[2] + cells[:, 2] + 1
    order = np.argsort(code)
    sorted_code = code[order]
    rows, cols = [], []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                if (dx, dy, dz) <= (0, 0, 0):
                    continue  # each pair once
                target = code + (dx * span[1] + dy) * span[2] + dz
                pos = np.clip(np.searchsorted(sorted_code, target), 0, len(code) - 1)
                hit = sorted_code[pos] == target
                rows.append(np.flatnonzero(hit))
                cols.append(order[pos[hit]])
    r, c = np.concatenate(rows), np.concatenate(cols)
    w = np.maximum(np.linalg.norm(points[r] - points[c], axis=1), 1e-12)
    n = len(cells)
    return coo_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))), shape=(n, n)).tocsr()


class NonlinearSphericalShells:
    """The skeleton curve of a volume (see the module docstring).

    Parameters
    ----------
    neighborhood : str
        ``voxel``: the 26-neighbour adjacency of the (thinned) voxels; ``knn``: k nearest
        neighbours (k = 6 gives spurious leaves on voxel volumes; 10-16 joins limbs that
        nearly touch).
    n_neighbors : int
        k of the k-NN graph.
    n_shells : int
        Thinner shells (40, with ``min_branch_shells`` 4) keep limbs that pass near each other
        apart a little more often (five limbs in 50 of 55 limbs-apart frames of real takes
        against the defaults' 49; 38 of 38 both), but on carved volumes of touching limbs
        they also keep more of the hull's bumps as limbs (benchmarks/capture_accuracy.py).
    landmarks : int, "auto" or None
        Landmark MDS with this many MaxMin landmarks; None: exact Isomap.
    separation : float
        Sweep-and-prune separation in shell widths.
    min_branch_shells : int
        Shorter branches to a leaf are noise.
    max_points : int
        The volume is thinned to at most this many points first.
    split_disconnected : bool
        Also split a shell's sweep-and-prune cluster where the volume's graph does not join
        its points inside the shell (pieces of fewer than 4 points stay): a hand hanging
        beside a thigh is near it in the intrinsic space too, but not joined to it in the
        shell. The seed clusters by intrinsic proximity alone (``False``).
    random_state : int

    Attributes
    ----------
    curve_ : SkeletonCurve
    points_ : ndarray (N, 3)
        The thinned volume points used (largest component).
    embedding_ : ndarray (N, 3)
        Their intrinsic coordinates.
    shell_ : ndarray (N,) int
    residual_variance_ : float
    """

    def __init__(self, neighborhood: str = "voxel", n_neighbors: int = 12, n_shells: int = 25,
                 landmarks: int | str | None = 150, separation: float = 2.0, min_branch_shells: int = 3,
                 max_points: int = 4000, split_disconnected: bool = True, random_state: int = 0):
        self.neighborhood = neighborhood
        self.n_neighbors = n_neighbors
        self.n_shells = n_shells
        self.landmarks = landmarks
        self.separation = separation
        self.min_branch_shells = min_branch_shells
        self.max_points = max_points
        self.split_disconnected = split_disconnected
        self.random_state = random_state

    def fit(self, points: np.ndarray) -> NonlinearSphericalShells:
        from scipy.sparse.csgraph import connected_components

        from pdbv.derive.isomap import SpatialIsomap, knn, symmetric_graph

        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise CaptureError(f"points must be (N, 3), got shape {points.shape}")
        if len(points) <= max(self.n_neighbors + 1, 20):
            raise CaptureError(f"{len(points)} volume points are too few for a skeleton curve")
        if self.neighborhood not in ("voxel", "knn"):
            raise CaptureError(f"neighborhood must be voxel or knn, got {self.neighborhood!r}")
        thin, cells, _ = thin_points(points, self.max_points)
        n = len(thin)
        if self.neighborhood == "voxel":
            graph = cell_graph(cells, thin)
        else:
            idx, dist = knn(thin, self.n_neighbors)
            graph = symmetric_graph(n, np.repeat(np.arange(n), self.n_neighbors), idx.ravel(), dist.ravel())
        _, labels = connected_components(graph, directed=False)
        keep = np.flatnonzero(labels == np.bincount(labels).argmax())
        X = thin[keep]
        graph = graph[keep][:, keep]
        iso = SpatialIsomap(n_neighbors=self.n_neighbors, n_components=3, landmarks=self.landmarks,
                            random_state=self.random_state)
        Y = iso.embed_graph(graph, X)
        self.points_, self.embedding_ = X, Y
        self.residual_variance_ = iso.residual_variance_
        self.curve_ = self._curve(X, Y, graph)
        return self

    def fit_transform(self, points: np.ndarray) -> SkeletonCurve:
        return self.fit(points).curve_

    # the shells, their clusters and the tree

    def _curve(self, X: np.ndarray, Y: np.ndarray, graph) -> SkeletonCurve:
        from pdbv.derive.grouping import sweep_and_prune

        r = np.linalg.norm(Y - Y.mean(axis=0), axis=1)
        width = max(float(r.max()) / self.n_shells, 1e-12)
        shell = np.minimum((r / width).astype(int), self.n_shells - 1)
        self.shell_ = shell
        cluster = np.full(len(X), -1)
        members, cluster_shell = [], []
        for s in range(self.n_shells):
            idx = np.flatnonzero(shell == s)
            if not idx.size:
                continue
            labels = sweep_and_prune(Y[idx], self.separation * width) if len(idx) > 1 else np.zeros(1, int)
            if self.split_disconnected and len(idx) > 1:
                labels = _split_by_graph(labels, graph[idx][:, idx])
            for lab in np.unique(labels):
                cluster[idx[labels == lab]] = len(members)
                members.append(idx[labels == lab])
                cluster_shell.append(s)
        cluster_shell = np.array(cluster_shell)
        m = len(members)
        # Edge counts between clusters: who overlaps whom.
        coo = graph.tocoo()
        a, b = cluster[coo.row], cluster[coo.col]
        links = np.zeros((m, m))
        np.add.at(links, (a, b), 1.0)
        means = np.array([Y[ix].mean(axis=0) for ix in members])
        parents = np.full(m, -1)
        order = np.argsort(cluster_shell, kind="stable")
        first_shell = cluster_shell[order[0]]
        root = max((c for c in range(m) if cluster_shell[c] == first_shell), key=lambda c: len(members[c]))
        for c in order:
            if c == root:
                continue
            inner = np.flatnonzero(cluster_shell < cluster_shell[c])
            if not inner.size:
                parents[c] = root
                continue
            below = inner[cluster_shell[inner] == cluster_shell[inner].max()]
            counts = links[c, below]
            if counts.max() > 0:
                parents[c] = below[int(np.argmax(counts))]
            else:
                parents[c] = inner[int(np.argmin(np.linalg.norm(means[inner] - means[c], axis=1)))]
        return _refine(X, Y, r, members, cluster_shell, parents, root, self.min_branch_shells)


def _split_by_graph(labels: np.ndarray, graph, min_piece: int = 4) -> np.ndarray:
    """``labels`` refined by the connected components of ``graph`` (the points' adjacency);
    a piece of fewer than ``min_piece`` points stays with its group's largest piece (a
    voxel or two cut off by the shell's boundary is not a limb)."""
    from scipy.sparse.csgraph import connected_components

    _, comp = connected_components(graph, directed=False)
    _, piece = np.unique(labels.astype(np.int64) * (comp.max() + 1) + comp, return_inverse=True)
    piece = piece.ravel()
    counts = np.bincount(piece)
    small = counts[piece] < min_piece
    if small.any():
        for group in np.unique(labels[small]):
            in_group = labels == group
            largest = np.bincount(piece[in_group]).argmax()
            piece[in_group & small] = largest
    _, out = np.unique(piece, return_inverse=True)
    return out.ravel()


def _refine(X, Y, r, members, shells, parents, root, min_branch_shells) -> SkeletonCurve:
    tree = _ClusterTree(members, shells, parents, root)
    tree.merge_root_chain()
    changed = True
    while changed:
        changed = tree.prune_noise_branches(min_branch_shells)
        changed = tree.merge_adjacent_branchings() or changed
    return tree.curve(X, Y, r)


class _ClusterTree:
    """The shell clusters as a tree (``parents``; ``members`` the points of each), refined
    by merging nodes into others (:meth:`absorb`)."""

    def __init__(self, members, shells, parents, root):
        self.members = [np.asarray(mm) for mm in members]
        self.shells, self.parents, self.root = shells, parents, root
        self.alive = np.ones(len(self.members), dtype=bool)

    def children(self, i: int) -> list:
        return [c for c in np.flatnonzero(self.alive & (self.parents == i))]

    def absorb(self, into: int, node: int) -> None:
        self.members[into] = np.concatenate([self.members[into], self.members[node]])
        for c in self.children(node):
            self.parents[c] = into
        self.alive[node] = False

    def merge_root_chain(self) -> None:
        """The root: the chain of innermost shells with a single cluster each."""
        root = self.root
        while True:
            ch = self.children(root)
            if len(ch) != 1 or sum(self.alive & (self.shells == self.shells[ch[0]])) != 1:
                break
            self.absorb(root, ch[0])
            self.shells[root] = self.shells[ch[0]]

    def prune_noise_branches(self, min_branch_shells: int) -> bool:
        """Noise branches (indicator node -> leaf in fewer than ``min_branch_shells`` shells)
        merged into the node they hang from; whether any was."""
        changed = False
        for leaf in [i for i in np.flatnonzero(self.alive) if not self.children(i) and i != self.root]:
            path = [leaf]
            while self.parents[path[-1]] >= 0 and len(self.children(self.parents[path[-1]])) == 1 \
                    and self.parents[path[-1]] != self.root:
                path.append(self.parents[path[-1]])
            top = self.parents[path[-1]]
            if top < 0 or len(path) >= min_branch_shells:
                continue
            if top != self.root and len(self.children(top)) < 2:
                continue
            for node in path:
                self.absorb(top, node)
            changed = True
        return changed

    def merge_adjacent_branchings(self) -> bool:
        """Two branching nodes in adjacent shells are one: the first such pair merged."""
        for i in np.flatnonzero(self.alive):
            p = self.parents[i]
            if p < 0 or not self.alive[p] or len(self.children(i)) < 2 or len(self.children(p)) < 2:
                continue
            if abs(self.shells[i] - self.shells[p]) <= 1:
                self.absorb(p, i)
                return True
        return False

    def curve(self, X, Y, r) -> SkeletonCurve:
        """The skeleton curve of the living nodes, root first."""
        root, parents = self.root, self.parents
        keep = np.flatnonzero(self.alive)
        new_index = {old: k for k, old in enumerate([root, *[i for i in keep if i != root]])}
        point_nodes = np.full(len(X), -1)
        pts, intr, sizes, new_parents, new_shells = [], [], [], [], []
        for old in sorted(new_index, key=new_index.get):
            ix = self.members[old]
            point_nodes[ix] = new_index[old]
            if old != root and not self.children(old) and len(ix) > 3:  # a leaf: its outer half, nearer the extremity
                ix = ix[r[ix] >= np.median(r[ix])]
            pts.append(X[ix].mean(axis=0))
            intr.append(Y[ix].mean(axis=0))
            sizes.append(len(self.members[old]))
            new_parents.append(-1 if parents[old] < 0 or old == root else new_index[parents[old]])
            new_shells.append(self.shells[old])
        return SkeletonCurve(np.array(pts), np.array(intr), np.array(new_parents), np.array(new_shells),
                             np.array(sizes), point_nodes)
