"""Model and motion capture from skeleton curves (the seed's App. A.1.3), in three passes.

1. Per frame, every branch of the skeleton curve (indicator node to indicator node) is split
   into links: starting at its first node, skeleton points are included while they stay near
   the chord from the first to the last included point; where the largest distance from the
   chord exceeds ``bend`` times the chord's length, a joint is placed at the last point that
   kept it straight. (The seed thresholds the skewness of the volume points about that line;
   the skeleton points are the means of those volume points, and their distance to the chord
   is a steadier test of the same bend.) Joints are recorded as fractions of the branch's
   arc length.
2. The per-frame models are aligned (see :func:`align_by_leaves`): leaves correspond frame
   to frame by position about the root, and every branch of the reference frame's tree is
   found in each frame along the root-to-leaf path at the arc-length fractions it spans in
   the reference. (The seed matched branches by parent distance, angle and length; NSS
   moves its branching nodes between frames, so branch-to-branch matching broke the trees
   apart where the limbs themselves still matched.) Each model branch gets the mean number
   of links and its joints at the density peaks of the aligned joint fractions.
3. The model is fitted to every frame: joints at their fractions along the frame's branch;
   a branch missing from some frames interpolated there (about the root) between the frames
   that show it; positions low-pass filtered over time (Butterworth, ``cutoff`` Hz); joint frames from
   link directions (Z along the link, Y = Z x parent X, X = Y x Z; the root aligned with the
   world) and local rotations relative to the parent: a :class:`~ingest.Motion` whose
   skeleton is the derived one (branching joints have one zero-length child per branch).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pdbv.ingest import Motion, Skeleton, continuous_quaternions

from .errors import CaptureError
from .nss import SkeletonCurve


@dataclass
class Branch:
    """One branch of a frame's skeleton curve: its node polyline and link splits."""

    nodes: list                 # node indices, from the start (indicator) node to the end
    points: np.ndarray          # (n, 3) Euclidean polyline
    parent: int                 # index of the branch that ends where this one starts, -1: at the root
    splits: list = field(default_factory=list)  # joint fractions of arc length, inside (0, 1)

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())

    def at(self, fractions: Sequence[float]) -> np.ndarray:
        """Points (k, 3) at arc-length fractions of the polyline."""
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        total = max(s[-1], 1e-12)
        return np.stack([np.interp(np.asarray(fractions) * total, s, self.points[:, a]) for a in range(3)], axis=1)


def frame_branches(curve: SkeletonCurve, bend: float = 0.12) -> list[Branch]:
    """Pass 1 on one frame: the branches of a skeleton curve with their link splits."""
    paths = curve.branches()
    ends = {p[-1]: i for i, p in enumerate(paths)}
    out = []
    for path in paths:
        pts = curve.points[path]
        out.append(Branch(path, pts, ends.get(path[0], -1), _splits(pts, bend)))
    return out


def _splits(points: np.ndarray, bend: float) -> list[float]:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    total = max(arc[-1], 1e-12)
    splits, start = [], 0
    for j in range(start + 2, len(points)):
        a, b = points[start], points[j]
        chord = b - a
        n = np.linalg.norm(chord)
        if n < 1e-9:
            continue
        mid = points[start + 1:j] - a
        dist = np.linalg.norm(mid - np.outer(mid @ chord / n, chord / n), axis=1)
        if dist.max() > bend * n:
            start = j - 1
            if 0.05 < arc[start] / total < 0.95:
                splits.append(float(arc[start] / total))
    return splits


@dataclass
class KinematicModel:
    """The normalized model of a sequence.

    Attributes
    ----------
    parents : list of int
        Per model branch, the branch it hangs from (-1: the root).
    fractions : list of ndarray
        Per branch, the joints inside it as arc-length fractions.
    lengths : list of ndarray
        Per branch, its link lengths (metres), one more than its joints.
    """

    parents: list
    fractions: list
    lengths: list


def _root_paths(curve: SkeletonCurve) -> dict[int, list[int]]:
    """Node path from the root to every leaf."""
    out = {}
    for leaf in curve.leaves:
        path = [int(leaf)]
        while curve.parents[path[-1]] >= 0:
            path.append(int(curve.parents[path[-1]]))
        out[int(leaf)] = path[::-1]
    return out


def _arc(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def align_by_leaves(curves: Sequence[SkeletonCurve], bend: float = 0.12, max_jump: float = 0.5,
                    samples: int = 24, min_share: float = 0.2) -> tuple[list, list, list[int]]:
    """Pass 2, alignment: per frame, a :class:`Branch` for every model branch (or None).

    The model's branches are those of the first frame with the most leaves that at least
    ``min_share`` of the frames show. Leaves correspond frame to frame by their positions about the root (Hungarian
    assignment, at most ``max_jump`` metres apart), each frame matched to its aligned
    neighbour nearer the reference; a model branch is found in a frame along the path from
    the root to the leaf it leads to, at the arc-length fractions it spans in the reference
    (limb paths are comparable across frames where NSS's branching points are not).
    """
    from scipy.optimize import linear_sum_assignment

    n_leaves = np.array([len(c.leaves) for c in curves])
    # The most limbs that a good share of the frames show: limbs merge in some frames (they
    # touch) far more often than noise adds one.
    common = [n for n in np.unique(n_leaves) if np.mean(n_leaves == n) >= min_share]
    target = max(common) if common else np.bincount(n_leaves).argmax()
    ref = int(np.flatnonzero(n_leaves == target)[0])
    ref_branches = frame_branches(curves[ref], bend)
    ref_paths = _root_paths(curves[ref])
    model_leaves = list(ref_paths)
    model_parents = [b.parent for b in ref_branches]
    # Each model branch: a leaf below it and the fractions of that leaf's path it spans.
    spans = []
    for b in ref_branches:
        leaf = next(lf for lf in model_leaves if b.nodes[-1] in ref_paths[lf])
        path = ref_paths[leaf]
        arc = _arc(curves[ref].points[path])
        i0, i1 = path.index(b.nodes[0]), path.index(b.nodes[-1])
        spans.append((model_leaves.index(leaf), arc[i0] / arc[-1], arc[i1] / arc[-1]))
    leaf_maps: list = [None] * len(curves)
    leaf_maps[ref] = list(model_leaves)

    def rel(t: int, leaves) -> np.ndarray:
        return np.array([curves[t].points[lf] - curves[t].points[0] if lf is not None else np.full(3, np.nan)
                         for lf in leaves])

    def match(t: int, last: np.ndarray, age: np.ndarray) -> list:
        """Frame t's leaf for each model leaf, near where that leaf was last seen (``last``,
        ``age`` frames ago: the farther back, the farther it may have moved)."""
        cand = [int(x) for x in curves[t].leaves]
        out: list = [None] * len(model_leaves)
        known = [i for i in range(len(model_leaves)) if not np.isnan(last[i, 0])]
        if not cand or not known:
            return out
        cost = np.linalg.norm(last[known][:, None] - rel(t, cand)[None], axis=-1)
        for r, c in zip(*linear_sum_assignment(cost), strict=True):
            if cost[r, c] <= max_jump * age[known[r]]:
                out[known[r]] = cand[c]
        return out

    for frames_order in (range(ref + 1, len(curves)), range(ref - 1, -1, -1)):
        last = rel(ref, leaf_maps[ref])  # a leaf lost for some frames is looked for where it was last seen
        age = np.ones(len(model_leaves))
        for t in frames_order:
            leaf_maps[t] = match(t, last, age)
            now = rel(t, leaf_maps[t])
            lost = np.isnan(now[:, 0])
            last = np.where(lost[:, None], last, now)
            age = np.where(lost, age + 1, 1.0)
    frames, maps = [], []
    for t, curve in enumerate(curves):
        paths = _root_paths(curve)
        branches = []
        for m, (li, f0, f1) in enumerate(spans):
            leaf = leaf_maps[t][li]
            if leaf is None:
                branches.append(None)
                continue
            whole = Branch(paths[leaf], curve.points[paths[leaf]], -1)
            pts = whole.at(np.linspace(f0, f1, samples))
            branches.append(Branch([], pts, model_parents[m], _splits(pts, bend)))
        frames.append(branches)
        maps.append([m if br is not None else None for m, br in enumerate(branches)])
    return frames, maps, model_parents


def _density_peaks(values: np.ndarray, k: int, bandwidth: float = 0.04) -> np.ndarray:
    """The ``k`` highest peaks of a Gaussian density of values in (0, 1), at least 0.1 apart."""
    if k <= 0:
        return np.zeros(0)
    if values.size == 0:
        return np.linspace(0, 1, k + 2)[1:-1]
    grid = np.linspace(0, 1, 401)
    dens = np.exp(-0.5 * ((grid[:, None] - values[None]) / bandwidth) ** 2).sum(axis=1)
    peaks = [i for i in range(1, len(grid) - 1) if dens[i] >= dens[i - 1] and dens[i] > dens[i + 1]]
    chosen: list[float] = []
    for i in sorted(peaks, key=lambda i: -dens[i]):
        if all(abs(grid[i] - c) >= 0.1 for c in chosen):
            chosen.append(float(grid[i]))
        if len(chosen) == k:
            break
    return np.sort(np.array(chosen))


def derive_model(frames: list[list[Branch]], maps: list, model_parents: list[int]) -> KinematicModel:
    """Pass 2, normalization: links per branch and joint fractions at density peaks."""
    n_model = len(model_parents)
    fractions = []
    for m in range(n_model):
        matched = [frames[t][i] for t, mp in enumerate(maps) if (i := mp[m]) is not None]
        n_links = int(round(np.mean([len(b.splits) + 1 for b in matched])))
        fractions.append(_density_peaks(np.array([s for b in matched for s in b.splits]), n_links - 1))
    lengths = []
    for m in range(n_model):
        f = np.concatenate([[0.0], fractions[m], [1.0]])
        per = [np.linalg.norm(np.diff(frames[t][i].at(f), axis=0), axis=1)
               for t, mp in enumerate(maps) if (i := mp[m]) is not None]
        lengths.append(np.mean(per, axis=0))
    return KinematicModel(list(model_parents), fractions, lengths)


def _lowpass(x: np.ndarray, frame_rate: float, cutoff: float) -> np.ndarray:
    from scipy.signal import butter, filtfilt

    if cutoff <= 0 or cutoff >= 0.5 * frame_rate or len(x) < 10:
        return x
    b, a = butter(2, cutoff / (0.5 * frame_rate))
    return filtfilt(b, a, x, axis=0)


def fit_motion(model: KinematicModel, frames: list[list[Branch]], maps: list, roots: np.ndarray,
               frame_rate: float, cutoff: float = 6.0) -> Motion:
    """Pass 3: the model's motion over the frames (see the module docstring)."""
    from scipy.spatial.transform import Rotation

    n_frames, n_model = len(frames), len(model.parents)
    # Joint positions per model branch and frame: start, inside joints, end.
    chains = [np.full((n_frames, len(model.fractions[m]) + 2, 3), np.nan) for m in range(n_model)]
    for t in range(n_frames):
        for m in range(n_model):
            i = maps[t][m]
            if i is not None:
                chains[m][t] = frames[t][i].at(np.concatenate([[0.0], model.fractions[m], [1.0]]))
    roots = np.asarray(roots, dtype=np.float64)
    frames_all = np.arange(n_frames)
    for m in range(n_model):
        # A branch not seen in some frames (merged with another limb there) moves, about the
        # root, from its pose where it was last seen to its pose where it is seen next.
        rel = chains[m] - roots[:, None]
        good = ~np.isnan(rel[:, 0, 0])
        if not good.any():
            rel[:] = 0.0
        elif not good.all():
            seen = np.flatnonzero(good)
            flat = rel.reshape(n_frames, -1)
            rel = np.stack([np.interp(frames_all, seen, flat[seen, c]) for c in range(flat.shape[1])],
                           axis=1).reshape(rel.shape)
        chains[m] = _lowpass(rel, frame_rate, cutoff) + _lowpass(roots, frame_rate, cutoff)[:, None]
    roots = _lowpass(roots, frame_rate, cutoff)

    names, parents, offsets, world = ["root"], [-1], [np.zeros(3)], [np.broadcast_to(np.eye(3), (n_frames, 3, 3))]
    end_joint: dict[int, int] = {}
    end_sites = []
    order = _branch_order(model.parents)
    from pdbv.ingest.motion import EndSite

    for m in order:
        parent_joint = 0 if model.parents[m] < 0 else end_joint[model.parents[m]]
        pts = chains[m]
        n_inside = len(model.fractions[m])
        prev = parent_joint
        for k in range(n_inside + 1):  # joints at the start and inside, each with its link
            z = pts[:, k + 1] - pts[:, k]
            frame = _link_frames(z, world[prev])
            names.append(f"b{m}_j{k}")
            parents.append(prev)
            offsets.append(np.zeros(3) if k == 0 else np.array([0.0, 0.0, model.lengths[m][k - 1]]))
            world.append(frame)
            prev = len(names) - 1
        if m not in model.parents:  # a limb's end
            end_sites.append(EndSite(prev, np.array([0.0, 0.0, model.lengths[m][-1]])))
        else:  # a branching joint: the end of this branch, where its children start
            names.append(f"b{m}_end")
            parents.append(prev)
            offsets.append(np.array([0.0, 0.0, model.lengths[m][-1]]))
            world.append(world[prev])
            end_joint[m] = len(names) - 1
    n_joints = len(names)
    rotations = np.zeros((n_frames, n_joints, 4))
    for j in range(n_joints):
        local = world[j] if parents[j] < 0 else np.einsum("fji,fjk->fik", world[parents[j]], world[j])
        rotations[:, j] = Rotation.from_matrix(local).as_quat()
    rotations = continuous_quaternions(rotations)
    translations = np.broadcast_to(np.asarray(offsets), (n_frames, n_joints, 3)).copy()
    translations[:, 0] = roots
    channels = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")] + \
               [("Zrotation", "Xrotation", "Yrotation")] * (n_joints - 1)
    skeleton = Skeleton(tuple(names), np.array(parents), np.array(offsets), tuple(channels), tuple(end_sites))
    return Motion(skeleton, rotations, translations, frame_rate,
                  {"units": "m", "source": "capture", "skeleton_family": None})


def _branch_order(parents: list[int]) -> list[int]:
    """Model branches parents first (depth first from the root)."""
    out: list[int] = []

    def visit(p: int) -> None:
        for m, q in enumerate(parents):
            if q == p:
                out.append(m)
                visit(m)

    visit(-1)
    return out


def _link_frames(z: np.ndarray, parent: np.ndarray) -> np.ndarray:
    """World frames (F, 3, 3) with Z along ``z`` (F, 3), Y = Z x parent X, X = Y x Z; columns are axes."""
    z = z / np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-12)
    px, py = parent[:, :, 0], parent[:, :, 1]
    y = np.cross(z, px)
    weak = np.linalg.norm(y, axis=1) < 1e-6  # the link along the parent's X: use its Y instead
    y[weak] = np.cross(z[weak], np.cross(py[weak], z[weak]))
    y /= np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=2)


def capture_motion(curves: Sequence[SkeletonCurve], frame_rate: float, bend: float = 0.12,
                   cutoff: float = 6.0) -> tuple[Motion, KinematicModel, list]:
    """The three passes over a sequence of skeleton curves: the motion, its model, and the
    per-frame branch maps (model branch -> frame branch or None)."""
    if not curves:
        raise CaptureError("no skeleton curves")
    frames, maps, model_parents = align_by_leaves(curves, bend)
    roots = np.array([c.points[0] for c in curves])
    model = derive_model(frames, maps, model_parents)
    return fit_motion(model, frames, maps, roots, frame_rate, cutoff), model, maps


def matched_joint_errors(derived: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per frame, the mean distance (m) between derived joints (F, J, 3) and reference joints
    (F, K, 3) paired one to one by the Hungarian assignment (joints at the same place, such
    as a branching joint and its zero-length children, count once)."""
    from scipy.optimize import linear_sum_assignment

    out = np.zeros(len(derived))
    for t in range(len(derived)):
        pts = np.unique(np.round(derived[t], 6), axis=0)
        d = np.linalg.norm(pts[:, None] - reference[t][None], axis=-1)
        rows, cols = linear_sum_assignment(d)
        out[t] = d[rows, cols].mean()
    return out


# Where a human's joints lie along a limb from the point it leaves the trunk to its tip, as
# fractions of that length (adult proportions); used to label a captured five-limb model.
LIMB_FRACTIONS = {"leg": {"hip": 0.08, "knee": 0.5, "ankle": 0.9}, "arm": {"shoulder": 0.1, "elbow": 0.5,
                                                                           "wrist": 0.88},
                  "head": {"head": 0.5}}


def human_joint_positions(motion: Motion, up_axis: int = 1, forward: np.ndarray | None = None) -> dict:
    """Canonical joint positions (name -> (F, 3)) of a captured model with five limbs, so a
    human-only consumer (retargeting to the humanoid) can take it.

    The two limbs whose tips are lowest are the legs, the shortest of the others the head,
    the remaining two the arms; joints sit at adult fractions along each limb (``LIMB_FRACTIONS``);
    the pelvis where the legs part, the neck where the head leaves, the chest between them.
    Left is the side of ``up x forward``, forward being the root's travel when it travels
    (more than 0.3 m), else +z: a volume shows no face, so a still subject may come out
    mirrored.

    Raises
    ------
    ValueError
        When the model does not have five limbs.
    """
    sk = motion.skeleton
    if len(sk.end_sites) != 5:
        raise CaptureError(f"the captured model has {len(sk.end_sites)} limbs, not the five of a human body")
    pos = motion.joint_positions()
    tips = motion.end_site_positions()
    paths = []
    for site in sk.end_sites:
        path = [site.parent]
        while sk.parents[path[-1]] >= 0:
            path.append(int(sk.parents[path[-1]]))
        paths.append(path[::-1])
    up = np.eye(3)[up_axis]
    root = pos[:, 0]
    order = np.argsort([float(np.mean((tips[:, e] - root) @ up)) for e in range(5)])
    legs = [int(e) for e in order[:2]]

    def parting(e: int, others) -> int:
        """The index in limb e's path where it leaves every other limb's path."""
        shared = [k for k, j in enumerate(paths[e]) if any(j in paths[o] for o in others)]
        return shared[-1] if shared else 0

    def along(e: int, start: int, fraction: float) -> np.ndarray:
        poly = np.concatenate([pos[:, paths[e][start:]], tips[:, e:e + 1]], axis=1)  # (F, n, 3)
        seg = np.linalg.norm(np.diff(poly, axis=1), axis=2)
        arc = np.concatenate([np.zeros((len(poly), 1)), np.cumsum(seg, axis=1)], axis=1)
        target = fraction * arc[:, -1]
        out = np.empty((len(poly), 3))
        for t in range(len(poly)):
            out[t] = [np.interp(target[t], arc[t], poly[t, :, a]) for a in range(3)]
        return out

    others = {e: [o for o in range(5) if o != e] for e in range(5)}

    def own_length(e: int) -> float:
        start = parting(e, others[e])
        poly = np.concatenate([pos[:, paths[e][start:]], tips[:, e:e + 1]], axis=1)
        return float(np.linalg.norm(np.diff(poly, axis=1), axis=2).sum(axis=1).mean())

    # Of the upper limbs the head is the short one (a raised hand can top it).
    upper = sorted((int(e) for e in order[2:]), key=own_length)
    head, arms = upper[0], upper[1:]
    travel = root[-1] - root[0]
    travel -= (travel @ up) * up
    if forward is None:
        forward = travel if np.linalg.norm(travel) > 0.3 else np.eye(3)[2]
    left_axis = np.cross(up, forward / np.linalg.norm(forward))
    out = {}
    for kind, pair in (("leg", legs), ("arm", arms)):
        side = sorted(pair, key=lambda e: -float(np.mean((tips[:, e] - root) @ left_axis)))
        for name, e in zip(("left", "right"), side, strict=True):
            start = parting(e, [o for o in others[e] if o not in pair]) if kind == "leg" else parting(e, others[e])
            for joint, fraction in LIMB_FRACTIONS[kind].items():
                out[f"{name}_{joint}"] = along(e, start, fraction)
    legs_part = paths[legs[0]][parting(legs[0], [legs[1]])]
    out["pelvis"] = pos[:, legs_part]
    out["neck"] = pos[:, paths[head][parting(head, others[head])]]
    out["head"] = along(head, parting(head, others[head]), LIMB_FRACTIONS["head"]["head"])
    out["chest"] = out["pelvis"] + 0.65 * (out["neck"] - out["pelvis"])
    return out
