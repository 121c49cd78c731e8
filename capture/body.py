"""A body of tapered capsules along the bones of a motion: the synthetic subject of a capture.

Each bone (parent joint to child joint, or joint to end site) longer than ``min_length``
becomes a capsule whose radii come from the child's canonical name (thigh, shank, upper
arm, ...), so CMU, Bandai Namco and IClone takes get the same build; joints without a
canonical name (a non-human skeleton) get ``default_radius``. Limbs taper as an adult's do
(thigh 55 cm round at the top, 38 cm above the knee): a capsule is a round cone, a sphere
of one radius at its start, one of another at its end and the cone tangent to both between
them (approximated by the truncated cone of the two radii, exact for equal radii).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pdbv.ingest import Motion
from pdbv.ingest.skeletons import family_of

from .errors import CaptureError

# Radius (m) at the start of the capsule ending at a joint with this canonical name: an
# adult's circumferences over 2 pi (thigh 55 cm, calf 37 cm, upper arm 32 cm, forearm 26 cm);
# the trunk as a round 90 cm.
RADII = {
    "spine": 0.14, "chest": 0.14, "chest2": 0.14, "neck": 0.06, "head": 0.06,
    "collar": 0.06, "shoulder": 0.06, "elbow": 0.051, "wrist": 0.042, "hand": 0.035,
    "hip": 0.1, "knee": 0.087, "ankle": 0.057, "toe": 0.04,
}
# ...and at its end, where the limb tapers: above the knee 38 cm, the ankle 22 cm, the elbow
# 26 cm, the wrist 17 cm. A capsule not named here keeps one radius.
END_RADII = {"knee": 0.06, "ankle": 0.035, "elbow": 0.041, "wrist": 0.027}
HEAD_RADIUS = 0.095
# Where a limb ends at a joint with no bone or end site beyond it (Bandai Namco's end sites
# have zero length): the extremity continues the last bone this far (m).
EXTREMITIES = {"head": 0.1, "wrist": 0.08, "ankle": 0.12, "toe": 0.05}


@dataclass
class CapsuleBody:
    """Capsules over the frames of a motion.

    Attributes
    ----------
    names : list of str
        One per capsule: the joint it ends at.
    starts, ends : ndarray (F, S, 3)
        Segment end points per frame, metres.
    radii : ndarray (S,)
        Radius at the start, metres.
    end_radii : ndarray (S,)
        Radius at the end, metres (default: ``radii``).
    """

    names: list
    starts: np.ndarray
    ends: np.ndarray
    radii: np.ndarray
    end_radii: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.radii = np.asarray(self.radii, dtype=float)
        self.end_radii = self.radii.copy() if self.end_radii is None else np.asarray(self.end_radii, dtype=float)

    @property
    def n_frames(self) -> int:
        return self.starts.shape[0]

    def lengths(self) -> np.ndarray:
        """Segment lengths of the first frame (S,)."""
        return np.linalg.norm(self.ends[0] - self.starts[0], axis=-1)


def occupancy(body: CapsuleBody, grid, frame: int) -> np.ndarray:
    """Ground-truth occupancy (X, Y, Z) bool of ``frame`` on a :class:`~capture.carving.VoxelGrid`:
    voxel centres inside a capsule (its truncated cone or either end's sphere, the union the
    renderer ray-casts). Each capsule only visits the voxels of its bounding box."""
    origin, size, shape = np.asarray(grid.origin), grid.voxel_size, np.asarray(grid.shape)
    occ = np.zeros(tuple(shape), dtype=bool)
    for a, b, r0, r1 in zip(body.starts[frame], body.ends[frame], body.radii, body.end_radii, strict=True):
        r = max(r0, r1)
        lo = np.clip(np.floor((np.minimum(a, b) - r - origin) / size - 0.5).astype(int), 0, shape)
        hi = np.clip(np.ceil((np.maximum(a, b) + r - origin) / size + 0.5).astype(int), 0, shape)
        if np.any(hi <= lo):
            continue
        axes = [origin[i] + (np.arange(lo[i], hi[i]) + 0.5) * size for i in range(3)]
        p = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        ab = b - a
        t = ((p - a) @ ab) / max(float(ab @ ab), 1e-12)
        axial = p - (a + t[..., None] * ab)
        cone = (t >= 0) & (t <= 1) & (np.sum(axial ** 2, axis=-1) <= (r0 + (r1 - r0) * np.clip(t, 0, 1)) ** 2)
        inside = cone | (np.sum((p - a) ** 2, axis=-1) <= r0 * r0) | (np.sum((p - b) ** 2, axis=-1) <= r1 * r1)
        occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] |= inside
    return occ


def capsule_body(motion: Motion, default_radius: float = 0.05, min_length: float = 0.02) -> CapsuleBody:
    """The capsule body of ``motion`` (see the module docstring)."""
    sk = motion.skeleton
    pos = motion.joint_positions()
    family = family_of(sk.names, motion.metadata)
    canon = {} if family is None else dict(family.canonical)
    if motion.metadata.get("canonical_names"):
        canon = {n: n for n in sk.names}

    def radius(joint: str) -> tuple[float, float]:
        # A joint without a canonical name in a known skeleton (a finger, a twist bone) is as
        # thick as its nearest named ancestor ends; in an unknown skeleton, default_radius.
        j = sk.index(joint)
        while j >= 0 and sk.names[j] not in canon:
            j = sk.parents[j] if canon else -1
        if j < 0:
            return default_radius, default_radius
        part = canon[sk.names[j]].removeprefix("left_").removeprefix("right_")
        start = RADII.get(part, default_radius)
        end = END_RADII.get(part, start)
        return (start, end) if sk.names[j] == joint else (end, end)

    names, starts, ends, radii, end_radii = [], [], [], [], []
    lengths = np.linalg.norm(sk.offsets, axis=1)
    # A joint whose position channels move it hangs from its parent by a translation, not a
    # bone (Bandai Namco's Hips under a joint_Root on the floor): no capsule between them.
    translated = np.ptp(motion.translations, axis=0).max(axis=1) > 1e-3
    for j, p in enumerate(sk.parents):
        if p < 0 or lengths[j] < min_length or translated[j]:
            continue
        names.append(sk.names[j])
        starts.append(pos[:, p])
        ends.append(pos[:, j])
        r0, r1 = radius(sk.names[j])
        radii.append(r0)
        end_radii.append(r1)
    if sk.end_sites:
        ends_pos = motion.end_site_positions()
        for e, site in enumerate(sk.end_sites):
            if np.linalg.norm(site.offset) < min_length:
                continue
            parent = sk.names[site.parent]
            kind = canon.get(parent, "")
            names.append(f"{parent}_end")
            starts.append(pos[:, site.parent])
            ends.append(ends_pos[:, e])
            # A head is a ball, not a stick.
            r = (HEAD_RADIUS if kind == "head" else RADII["hand"] if kind.endswith("wrist")
                 else RADII["toe"] if kind.endswith(("ankle", "toe")) else radius(parent)[1])
            radii.append(r)
            end_radii.append(r)
    for j, name in enumerate(sk.names):
        part = canon.get(name, "").removeprefix("left_").removeprefix("right_")
        if part not in EXTREMITIES or sk.parents[j] < 0:
            continue
        has_child = any(sk.parents[c] == j and lengths[c] >= min_length for c in range(len(sk.names)))
        has_site = any(site.parent == j and np.linalg.norm(site.offset) >= min_length for site in sk.end_sites)
        if has_child or has_site:
            continue
        direction = pos[:, j] - pos[:, sk.parents[j]]
        direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
        names.append(f"{name}_end")
        starts.append(pos[:, j])
        ends.append(pos[:, j] + EXTREMITIES[part] * direction)
        r = HEAD_RADIUS if part == "head" else RADII["hand"] if part == "wrist" else RADII["toe"]
        radii.append(r)
        end_radii.append(r)
    if not names:
        raise CaptureError("the skeleton has no bone longer than min_length")
    return CapsuleBody(names, np.stack(starts, axis=1), np.stack(ends, axis=1), np.asarray(radii), np.asarray(end_radii))


EXTREMITY_JOINTS = ("head", "left_wrist", "right_wrist", "left_ankle", "right_ankle")


def limb_capsules(motion: Motion, body: CapsuleBody | None = None, roots: tuple = EXTREMITY_JOINTS
                  ) -> dict[str, list[int]]:
    """The capsules of each limb, by limb: for a known skeleton those below each canonical
    joint of ``roots`` (default the head, hands and feet); for another skeleton, each leaf
    joint's."""
    sk = motion.skeleton
    body = body or capsule_body(motion)
    family = family_of(sk.names, motion.metadata)
    canon = {} if family is None else {c: j for j, c in family.canonical.items() if j in sk.names}
    if motion.metadata.get("canonical_names"):
        canon = {n: n for n in sk.names}
    end_joint = [n.removesuffix("_end") for n in body.names]

    def descendants(j: int) -> set[str]:
        out, stack = set(), [j]
        while stack:
            k = stack.pop()
            out.add(sk.names[k])
            stack.extend(int(c) for c in np.flatnonzero(sk.parents == k))
        return out

    groups: dict[str, list[int]] = {}
    if canon and all(e in canon for e in roots):
        for e in roots:
            names = descendants(sk.index(canon[e]))
            groups[e] = [i for i, j in enumerate(end_joint) if j in names and (body.names[i] != canon[e] or
                                                                                 body.names[i].endswith("_end"))]
    else:
        has_child = {sk.names[p] for p in sk.parents if p >= 0}
        for i, j in enumerate(end_joint):
            if j not in has_child or body.names[i].endswith("_end"):
                groups.setdefault(j, []).append(i)
    return {k: v for k, v in groups.items() if v}


def limb_tips(motion: Motion) -> dict[str, np.ndarray]:
    """Where each limb of :func:`limb_capsules` ends (F, 3): the point of its capsules
    farthest from the root (fingertips, toes, crown). The ground truth of NSS leaves."""
    body = capsule_body(motion)
    root = motion.joint_positions()[:, 0]
    tips = {}
    for name, caps in limb_capsules(motion, body).items():
        cand = body.ends[:, caps]                                    # (F, c, 3)
        far = np.argmax(np.linalg.norm(cand - root[:, None], axis=-1), axis=1)
        tips[name] = cand[np.arange(len(cand)), far]
    return tips


def limbs_touching(motion: Motion, gap: float = 0.02) -> np.ndarray:
    """Frames (F,) bool in which a forearm, shank or the head comes within ``gap`` metres of
    another of them or of the trunk (every other capsule: torso, upper arms, thighs) other
    than where it joins: the volumes of such frames cannot show that limb apart (the seed's
    "distinguishable limbs")."""
    body = capsule_body(motion)
    groups = limb_capsules(motion, body, ("head", "left_elbow", "right_elbow", "left_knee", "right_knee"))
    member = {i: name for name, caps in groups.items() for i in caps}
    trunk = [i for i in range(len(body.names)) if i not in member]
    t = np.linspace(0.0, 1.0, 12)
    samples = body.starts[:, :, None] + t[None, None, :, None] * (body.ends - body.starts)[:, :, None]  # (F, S, 12, 3)
    radius = body.radii[:, None] + t[None] * (body.end_radii - body.radii)[:, None]  # (S, 12)
    touching = np.zeros(body.n_frames, dtype=bool)
    names = list(groups)
    for a_i, a in enumerate(names):
        # The head sits on the neck: only the other limbs can touch it.
        others = [i for n in names[a_i + 1:] for i in groups[n]] + ([] if a == "head" else trunk)
        own = groups[a]
        for i in own:
            for j in others:
                # Where a limb hangs from the trunk it touches it: skip a trunk capsule that
                # shares an end point with the limb's first capsule.
                if j in trunk and np.min(np.linalg.norm(body.starts[:, i] - body.ends[:, j], axis=1)) < 1e-6:
                    continue
                d = np.linalg.norm(samples[:, i, :, None] - samples[:, j, None], axis=-1)
                touching |= (d - radius[i][:, None] - radius[j][None]).min(axis=(1, 2)) < gap
    return touching
