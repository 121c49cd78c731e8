"""A body of capsules along the bones of a motion: the synthetic subject of a capture.

Each bone (parent joint to child joint, or joint to end site) longer than ``min_length``
becomes a capsule whose radius comes from the child's canonical name (thigh, shank, upper
arm, ...), so CMU, Bandai Namco and IClone takes get the same build; joints without a
canonical name (a non-human skeleton) get ``default_radius``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ingest import Motion
from ingest.skeletons import family_of

# Radius (m) of the capsule ending at a joint with this canonical name: an adult's limb
# circumferences over 2 pi (thigh 55 cm, calf 37 cm, upper arm 32 cm, forearm 26 cm); the
# trunk as a round 90 cm.
RADII = {
    "spine": 0.14, "chest": 0.14, "chest2": 0.14, "neck": 0.06, "head": 0.06,
    "collar": 0.06, "shoulder": 0.06, "elbow": 0.051, "wrist": 0.042, "hand": 0.035,
    "hip": 0.1, "knee": 0.087, "ankle": 0.059, "toe": 0.04,
}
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
        Metres.
    """

    names: list
    starts: np.ndarray
    ends: np.ndarray
    radii: np.ndarray

    @property
    def n_frames(self) -> int:
        return self.starts.shape[0]

    def lengths(self) -> np.ndarray:
        """Segment lengths of the first frame (S,)."""
        return np.linalg.norm(self.ends[0] - self.starts[0], axis=-1)

    def contains(self, points: np.ndarray, frame: int) -> np.ndarray:
        """Whether each point (N, 3) is inside a capsule at ``frame`` (N,) bool."""
        points = np.asarray(points, dtype=np.float64)
        inside = np.zeros(len(points), dtype=bool)
        for a, b, r in zip(self.starts[frame], self.ends[frame], self.radii, strict=True):
            lo, hi = np.minimum(a, b) - r, np.maximum(a, b) + r
            near = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1) & ~inside)
            if not near.size:
                continue
            p = points[near]
            ab = b - a
            t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
            d2 = np.sum((p - (a + t[:, None] * ab)) ** 2, axis=1)
            inside[near[d2 <= r * r]] = True
        return inside


def capsule_body(motion: Motion, default_radius: float = 0.05, min_length: float = 0.02) -> CapsuleBody:
    """The capsule body of ``motion`` (see the module docstring)."""
    sk = motion.skeleton
    pos = motion.joint_positions()
    family = family_of(sk.names, motion.metadata)
    canon = {} if family is None else dict(family.canonical)
    if motion.metadata.get("canonical_names"):
        canon = {n: n for n in sk.names}

    def radius(joint: str) -> float:
        name = canon.get(joint)
        if name is None:
            return default_radius
        return RADII.get(name.removeprefix("left_").removeprefix("right_"), default_radius)

    names, starts, ends, radii = [], [], [], []
    lengths = np.linalg.norm(sk.offsets, axis=1)
    for j, p in enumerate(sk.parents):
        if p < 0 or lengths[j] < min_length:
            continue
        names.append(sk.names[j])
        starts.append(pos[:, p])
        ends.append(pos[:, j])
        radii.append(radius(sk.names[j]))
    if sk.end_sites:
        ends_pos = motion.end_site_positions()
        for e, site in enumerate(sk.end_sites):
            if np.linalg.norm(site.offset) < min_length:
                continue
            parent = sk.names[site.parent]
            kind = canon.get(parent, "")
            names.append(f"{parent}_end")
            starts.append(pos[:, site.parent])
            if kind == "head":  # a head is a ball, not a stick
                ends.append(ends_pos[:, e])
                radii.append(HEAD_RADIUS)
                continue
            ends.append(ends_pos[:, e])
            radii.append(RADII["hand"] if kind.endswith("wrist") else RADII["toe"] if kind.endswith(("ankle", "toe"))
                         else radius(parent))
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
        radii.append(HEAD_RADIUS if part == "head" else RADII["hand"] if part == "wrist" else RADII["toe"])
    if not names:
        raise ValueError("the skeleton has no bone longer than min_length")
    return CapsuleBody(names, np.stack(starts, axis=1), np.stack(ends, axis=1), np.asarray(radii))
