"""Operations on Motions: resampling, joint (DOF) selection, canonical naming, normalization.

Each operation returns a new Motion and appends a line to ``metadata['steps']``, so the
``motion`` artifact records everything that was done to the source.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .errors import MotionError
from .motion import POSITION_CHANNELS, Motion, Skeleton, continuous_quaternions
from .skeletons import BODY_JOINTS, CANONICAL_JOINTS, UPPER_BODY_JOINTS, family_of

DOF_PRESETS = ("full", "body", "upper-body")


def _with_step(metadata: dict, step: str, **extra) -> dict:
    out = dict(metadata)
    out["steps"] = [*metadata.get("steps", []), step]
    out.update(extra)
    return out


def resample(motion: Motion, frame_rate: float) -> Motion:
    """Resample to ``frame_rate`` fps: slerp for rotations, linear for translations.

    The new frames are at ``k / frame_rate`` for every such time within the source's
    duration, so poses at timestamps shared by both rates are kept exactly.
    """
    if not (np.isfinite(frame_rate) and frame_rate > 0):
        raise MotionError(f"target frame rate must be positive, got {frame_rate}")
    if np.isclose(frame_rate, motion.frame_rate, rtol=0, atol=1e-9):
        return motion
    src_t = motion.times
    n_new = int(np.floor(motion.duration * frame_rate + 1e-9)) + 1
    new_t = np.arange(n_new) / frame_rate
    new_t = np.minimum(new_t, src_t[-1])  # float round-off must not step past the last frame
    f, j = motion.rotations.shape[:2]
    ratio = motion.frame_rate / frame_rate
    exact = bool(np.isclose(ratio, round(ratio)) and round(ratio) >= 1)
    if exact:  # decimation by an integer factor: take the source frames themselves
        step = int(round(ratio))
        rotations = motion.rotations[::step][:n_new].copy()
        translations = motion.translations[::step][:n_new].copy()
    elif f == 1:
        rotations = np.broadcast_to(motion.rotations[0], (n_new, j, 4)).copy()
        translations = np.broadcast_to(motion.translations[0], (n_new, j, 3)).copy()
    else:
        rotations = np.empty((n_new, j, 4))
        translations = np.empty((n_new, j, 3))
        for k in range(j):
            rotations[:, k] = Slerp(src_t, Rotation.from_quat(motion.rotations[:, k]))(new_t).as_quat()
            for a in range(3):
                translations[:, k, a] = np.interp(new_t, src_t, motion.translations[:, k, a])
    meta = _with_step(
        motion.metadata,
        f"resampled {motion.frame_rate:g} -> {frame_rate:g} fps "
        f"({f'every {int(round(ratio))}th frame' if exact else 'slerp rotations, linear translations'})",
        frame_rate=float(frame_rate),
    )
    return Motion(motion.skeleton, continuous_quaternions(rotations), translations, float(frame_rate), meta)


def preset_joints(skeleton: Skeleton, preset: str, metadata: dict | None = None) -> list[str]:
    """Joint names of a DOF preset for a skeleton (``full``, ``body``, ``upper-body``).

    ``body`` and ``upper-body`` need a known skeleton family (for canonical names); they
    keep the joints with a canonical name in the preset's set, which drops fingers, toes,
    twist bones and dummy roots.
    """
    if preset == "full":
        return list(skeleton.names)
    if preset not in DOF_PRESETS:
        raise MotionError(f"unknown DOF preset {preset!r} (expected one of {', '.join(DOF_PRESETS)})")
    family = family_of(skeleton.names, metadata)
    wanted = set(BODY_JOINTS if preset == "body" else UPPER_BODY_JOINTS)
    # A joint's canonical name: its family's mapping, or the name itself when it already is
    # one (a motion renamed with --canonical keeps its family in the metadata).
    mapping = family.canonical if family is not None else {}
    names = [n for n in skeleton.names if mapping.get(n, n if n in CANONICAL_JOINTS else None) in wanted]
    if not names:
        raise MotionError(f"DOF preset {preset!r} found none of its joints in this skeleton "
                          f"({', '.join(skeleton.names[:6])}{', ...' if skeleton.n_joints > 6 else ''}): it needs a "
                          "known skeleton family or canonical joint names (pass explicit joints instead)")
    return names


def select_joints(motion: Motion, names: Sequence[str]) -> Motion:
    """Keep only joints ``names``; removed intermediate joints are absorbed into children.

    Each kept joint's local transform becomes its transform relative to its nearest kept
    ancestor (composing the rotations and translations of the removed joints between them),
    so world positions of kept joints are unchanged. Where that makes a joint's translation
    vary over time it gains position channels. End sites follow their joint if it is kept.
    """
    sk = motion.skeleton
    keep = sorted({sk.index(n) for n in names})
    if not keep:
        raise MotionError("no joints selected")
    if len(keep) == sk.n_joints:
        return motion
    keep_set = set(keep)
    new_parent = {}
    for k in keep:
        p = int(sk.parents[k])
        while p != -1 and p not in keep_set:
            p = int(sk.parents[p])
        new_parent[k] = p
    world_r, world_p = motion.world_transforms()
    f = motion.n_frames
    rotations = np.empty((f, len(keep), 4))
    translations = np.empty((f, len(keep), 3))
    offsets = np.empty((len(keep), 3))
    rest = Motion(sk, np.tile([0, 0, 0, 1.0], (1, sk.n_joints, 1)),
                  sk.offsets[None], motion.frame_rate).joint_positions()[0]
    channels = []
    for i, k in enumerate(keep):
        p = new_parent[k]
        if p == -1:
            rel_r, rel_p = world_r[:, k], world_p[:, k]
            offsets[i] = rest[k]
        else:
            inv = np.swapaxes(world_r[:, p], -1, -2)
            rel_r = inv @ world_r[:, k]
            rel_p = np.einsum("fab,fb->fa", inv, world_p[:, k] - world_p[:, p])
            offsets[i] = rest[k] - rest[p] if sk.parents[k] != p else sk.offsets[k]
        rotations[:, i] = Rotation.from_matrix(rel_r).as_quat()
        translations[:, i] = rel_p
        chans = sk.channels[k]
        moves = np.abs(rel_p - offsets[i]).max() > 1e-9 if f else False
        if moves and not any(c in POSITION_CHANNELS for c in chans):
            chans = POSITION_CHANNELS + tuple(chans)
        channels.append(chans)
    remap = {k: i for i, k in enumerate(keep)}
    new_sk = Skeleton(
        names=tuple(sk.names[k] for k in keep),
        parents=np.array([remap.get(new_parent[k], -1) for k in keep]),
        offsets=offsets,
        channels=tuple(channels),
        end_sites=tuple(e.__class__(remap[e.parent], e.offset) for e in sk.end_sites if e.parent in remap),
    )
    dropped = [sk.names[k] for k in range(sk.n_joints) if k not in keep_set]
    meta = _with_step(motion.metadata, f"kept {len(keep)} of {sk.n_joints} joints (dropped: {', '.join(dropped)})")
    return Motion(new_sk, continuous_quaternions(rotations), translations, motion.frame_rate, meta)


def canonical_names(motion: Motion) -> Motion:
    """Rename joints of a known skeleton family to the canonical names (others keep theirs)."""
    family = family_of(motion.skeleton.names, motion.metadata)
    if motion.metadata.get("canonical_names"):
        return motion
    if family is None:
        raise MotionError(
            "canonical joint names need a known skeleton (CMU 31-joint, Bandai Namco 22-joint, "
            "IClone CMU, DeepMimic humanoid); this one has " + ", ".join(motion.skeleton.names[:6]) + ", ..."
        )
    mapping = {n: c for n, c in family.canonical.items() if n in motion.skeleton.names}
    clash = set(mapping.values()) & (set(motion.skeleton.names) - set(mapping))
    if clash:
        raise MotionError(f"canonical names {sorted(clash)} already used by unmapped joints")
    meta = _with_step(motion.metadata, f"joint names {family.name} -> canonical", skeleton_family=family.name, canonical_names=True)
    return Motion(motion.skeleton.renamed(mapping), motion.rotations, motion.translations,
                  motion.frame_rate, meta)


@dataclass
class NormalizeParams:
    """Options of :func:`normalize` (and of the ``normalize_bvh`` stage).

    Attributes
    ----------
    units : str
        Source length unit: ``auto`` (per known source), ``m``, ``cm``, ``mm``, ``inch``, ``cmu``.
    frame_rate : float or None
        Resample to this rate (fps); None keeps the source rate.
    dofs : str
        Joint preset: ``full``, ``body`` (no fingers, toes, twist bones, dummy roots) or
        ``upper-body``.
    joints : list of str
        Explicit joint list (source names); overrides ``dofs`` when not empty.
    global_motion : bool
        Keep the roots' global position and orientation (the seed's 48 DOF); False holds
        every root at its first-frame position and orientation (the seed's 42 DOF).
    canonical : bool
        Rename joints to canonical names (needs a known skeleton).
    """

    units: str = "auto"
    frame_rate: float | None = None
    dofs: str = "full"
    joints: list = field(default_factory=list)
    global_motion: bool = True
    canonical: bool = False

    def to_dict(self) -> dict:
        return asdict(self)


def drop_global_motion(motion: Motion) -> Motion:
    """Hold every root's translation and rotation at their first-frame values."""
    rotations = motion.rotations.copy()
    translations = motion.translations.copy()
    for k in np.flatnonzero(motion.skeleton.parents == -1):
        rotations[:, k] = rotations[0, k]
        translations[:, k] = translations[0, k]
    meta = _with_step(motion.metadata, "global position and orientation removed (root held at frame 0)")
    return Motion(motion.skeleton, rotations, translations, motion.frame_rate, meta)


def normalize(motion: Motion, params: NormalizeParams) -> Motion:
    """Apply resampling, DOF selection, global-motion removal and canonical naming in turn."""
    if params.frame_rate:
        motion = resample(motion, float(params.frame_rate))
    names = list(params.joints) or preset_joints(motion.skeleton, params.dofs, motion.metadata)
    motion = select_joints(motion, names)
    if not params.global_motion:
        motion = drop_global_motion(motion)
    if params.canonical:
        motion = canonical_names(motion)
    return motion
