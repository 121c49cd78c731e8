"""The feature view that ``derive`` computes on: joint angles and end-effector positions.

Joint angles are the **exponential map** (rotation vector, radians) of each joint's local
rotation, taken from hemisphere-continuous quaternions with the sign kept (the angle runs
on past pi instead of folding back). Why not Euler angles: they jump by 360 degrees at
+-180 and degenerate at gimbal lock, which puts spurious steps into distances and
velocities; the exponential map is continuous for the rotations joints make and is
Euclidean near the rest pose, which is what Isomap's neighbourhoods assume.

Its limit: a rotation that keeps turning past a full turn from rest (a root spinning
through 360 degrees) still wraps there. That is why derive's features leave the root's
global orientation out by default (``include_root=False``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import MotionError
from .motion import Motion, continuous_quaternions
from .skeletons import END_EFFECTORS, family_of


@dataclass
class FeatureView:
    """A (frames x DOF) joint-angle array with names, plus end-effector positions.

    Attributes
    ----------
    values : ndarray, shape (F, D)
        Joint angles (exponential map, radians) and, with global motion, root position (m).
    dof_names : list of str, length D
        ``"<joint>.rx"``, ``.ry``, ``.rz`` and ``"<root>.tx"``...
    end_effectors : ndarray, shape (F, E, 3)
        World positions of hands, feet and head, metres.
    end_effector_names : list of str, length E
    frame_rate : float
    """

    values: np.ndarray
    dof_names: list
    end_effectors: np.ndarray
    end_effector_names: list
    frame_rate: float


def exponential_map(q: np.ndarray) -> np.ndarray:
    """Rotation vectors of quaternions ``(..., 4)`` in ``(x, y, z, w)``, sign kept.

    ``theta = 2 atan2(|v|, w)`` lies in ``[0, 2 pi)``: for a hemisphere-continuous sequence
    it is continuous in time, unlike scipy's ``as_rotvec`` which folds at pi.
    """
    q = np.asarray(q, dtype=np.float64)
    v = q[..., :3]
    s = np.linalg.norm(v, axis=-1)
    theta = 2.0 * np.arctan2(s, q[..., 3])
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(s > 1e-12, theta / np.where(s > 1e-12, s, 1.0), 2.0 / np.where(np.abs(q[..., 3]) > 0, q[..., 3], 1.0))
    return v * scale[..., None]


def end_effector_indices(motion: Motion, names: Sequence[str] | None = None) -> tuple[list[int], list[str]]:
    """Joint indices of end effectors: ``names``, or hands, feet and head by canonical name."""
    sk = motion.skeleton
    if names:
        return [sk.index(n) for n in names], list(names)
    family = family_of(sk.names, motion.metadata)
    canonical = motion.metadata.get("canonical_names")
    to_source = {c: s for s, c in family.canonical.items()} if family and not canonical else {}
    idx, found = [], []
    for canon in END_EFFECTORS:
        name = to_source.get(canon, canon)
        if canon == "head" and name not in sk.names:
            name = to_source.get("neck", "neck")  # the DeepMimic humanoid has no head joint
        if name in sk.names:
            idx.append(sk.index(name))
            found.append(canon)
    return idx, found


def feature_view(
    motion: Motion,
    *,
    joints: Sequence[str] | None = None,
    include_root: bool = True,
    end_effectors: Sequence[str] | None = None,
) -> FeatureView:
    """Joint-angle features and end-effector positions of a Motion.

    Parameters
    ----------
    motion : Motion
    joints : sequence of str, optional
        Joints whose angles to include (default: all joints with rotation channels, or
        all joints if none has any).
    include_root : bool
        Include the roots' rotation and translation (global motion); False gives only
        the joint angles below the roots.
    end_effectors : sequence of str, optional
        Joint names (default: hands, feet, head by canonical name).
    """
    sk = motion.skeleton
    if joints is None:
        idx = [k for k in range(sk.n_joints) if sk.rotation_order(k)] or list(range(sk.n_joints))
    else:
        idx = [sk.index(n) for n in joints]
    if not include_root:
        idx = [k for k in idx if sk.parents[k] != -1]
    if not idx:
        raise MotionError("feature view has no joints")
    angles = exponential_map(motion.rotations[:, idx])
    parts = [angles.reshape(motion.n_frames, -1)]
    names = [f"{sk.names[k]}.r{a}" for k in idx for a in "xyz"]
    if include_root:
        for k in np.flatnonzero(sk.parents == -1):
            parts.append(motion.translations[:, k])
            names += [f"{sk.names[k]}.t{a}" for a in "xyz"]
    ee_idx, ee_names = end_effector_indices(motion, end_effectors)
    positions = motion.joint_positions()[:, ee_idx] if ee_idx else np.zeros((motion.n_frames, 0, 3))
    return FeatureView(np.concatenate(parts, axis=1), names, positions, ee_names, motion.frame_rate)


def _up_axis(motion: Motion) -> int:
    axis = str(motion.metadata.get("up_axis", "y")).lower()
    if axis not in ("x", "y", "z"):
        raise MotionError(f"up_axis must be x, y or z, got {axis!r}")
    return "xyz".index(axis)


def heading_angles(motion: Motion, positions: np.ndarray | None = None) -> np.ndarray:
    """The body's heading per frame: the angle (radians) about the up axis of the line from
    the right hip to the left hip (else right to left shoulder; else the pelvis's own x axis
    for skeletons without known sides), measured in the ground plane.

    Parameters
    ----------
    motion : Motion
        Up axis from ``metadata["up_axis"]`` (``y`` unless recorded, as BVH is).
    positions : ndarray, shape (F, J, 3), optional
        ``motion.joint_positions()``, when the caller has it.

    Returns
    -------
    ndarray, shape (F,)
    """
    up = _up_axis(motion)
    a, b = [k for k in range(3) if k != up]
    P = motion.joint_positions() if positions is None else positions
    canon = _canonical_index(motion)
    for left, right in (("left_hip", "right_hip"), ("left_shoulder", "right_shoulder")):
        if left in canon and right in canon:
            across = P[:, canon[left]] - P[:, canon[right]]
            break
    else:
        rotations, _ = motion.world_transforms()
        across = rotations[:, _origin_joint(motion, canon), :, 0]
    return np.arctan2(across[:, a], across[:, b])


def _canonical_index(motion: Motion) -> dict[str, int]:
    names = motion.skeleton.names
    family = family_of(names, motion.metadata)
    if motion.metadata.get("canonical_names") or family is None:
        return {n: k for k, n in enumerate(names)}
    return {family.canonical[n]: k for k, n in enumerate(names) if n in family.canonical}


def _origin_joint(motion: Motion, canon: dict[str, int]) -> int:
    """The pelvis (by canonical name), else the first root's first child, else the first root."""
    if "pelvis" in canon:
        return canon["pelvis"]
    sk = motion.skeleton
    root = int(np.flatnonzero(sk.parents == -1)[0])
    children = sk.children(root)
    return children[0] if children and not sk.rotation_order(root) else root


# The chains whose bone lengths add up to a body's standing height (pelvis to head, one leg).
_HEIGHT_CHAINS = (("spine", "chest", "chest2", "neck", "head"), ("left_hip", "left_knee", "left_ankle"))


def body_size(motion: Motion) -> float:
    """A skeleton's size from its bone lengths, pose-independent: the bones from the pelvis
    to the head plus one leg's (about the standing height), by canonical name; for a
    skeleton without known names, half the summed length of every bone that does not hang
    from a root (a root's offset is where the take starts in the room, not a bone).

    Returns
    -------
    float
        Metres.
    """
    sk = motion.skeleton
    lengths = sk.bone_lengths()
    canon = _canonical_index(motion)
    chains = [[canon[n] for n in chain if n in canon] for chain in _HEIGHT_CHAINS]
    if all(chains):
        size = float(sum(lengths[k] for chain in chains for k in chain))
    else:
        roots = set(np.flatnonzero(sk.parents == -1).tolist())
        size = 0.5 * float(sum(lengths[k] for k in range(sk.n_joints) if sk.parents[k] not in roots | {-1}))
    if not np.isfinite(size) or size <= 0:
        raise MotionError("the skeleton has no bone lengths to measure its size by")
    return size


def body_frame_view(motion: Motion, *, joints: Sequence[str] | None = None, velocity_time: float = 1.0,
                    per_body_size: bool = True) -> FeatureView:
    """Joint positions in the frame of the body's heading, and how the body travels: features
    that do not depend on where in the room the performer stands or which way the room's
    axes point, nor on the skeleton's rotation conventions.

    Each joint's position relative to the pelvis, turned about the up axis by minus the
    take's heading (the circular mean of :func:`heading_angles` over the take: one turn per
    take, so turning within the take stays visible, as joint angles keep it in the pelvis's
    rotation); then the pelvis velocity in that same frame times ``velocity_time``, i.e. the
    displacement over that time, so that walking forwards, backwards and sideways differ
    (joint angles below the root cannot tell them apart).

    Parameters
    ----------
    motion : Motion
    joints : sequence of str, optional
        Joints whose positions to include (default: every joint); roots and the pelvis,
        the frame's origin, are left out.
    velocity_time : float
        Seconds; 0 leaves the travel out. At 1 s a walk's travel weighs about as much as
        a limb's swing (held out by style, 1 s classified the Bandai Namco locomotion
        better than 0.3 s: benchmarks/README.md).
    per_body_size : bool
        Divide positions and travel by :func:`body_size`, so that a child's wave and an
        adult's compare as the same movement (False: metres).

    Returns
    -------
    FeatureView
        ``values`` (F, 3 J' + 3) in body sizes (metres without ``per_body_size``),
        ``dof_names`` ``"<joint>.px"``, ``.py``, ``.pz``
        and ``"<pelvis>.vx"``..., and the world end-effector positions as :func:`feature_view`.
    """
    if not np.isfinite(velocity_time) or velocity_time < 0:
        raise MotionError(f"velocity_time must be >= 0 seconds, got {velocity_time}")
    sk = motion.skeleton
    P = motion.joint_positions()
    canon = _canonical_index(motion)
    origin = _origin_joint(motion, canon)
    idx = list(range(sk.n_joints)) if joints is None else [sk.index(n) for n in joints]
    idx = [k for k in idx if sk.parents[k] != -1 and k != origin]
    if not idx:
        raise MotionError("body-frame view has no joints besides the root and pelvis")
    up = _up_axis(motion)
    turn = -float(np.angle(np.exp(1j * heading_angles(motion, P)).mean()))
    rel = _turn(P[:, idx] - P[:, origin:origin + 1], turn, up)
    parts = [rel.reshape(motion.n_frames, -1)]
    names = [f"{sk.names[k]}.p{a}" for k in idx for a in "xyz"]
    if velocity_time > 0:
        velocity = np.gradient(P[:, origin], axis=0) * motion.frame_rate if motion.n_frames > 1 \
            else np.zeros((motion.n_frames, 3))
        parts.append(velocity_time * _turn(velocity, turn, up))
        names += [f"{sk.names[origin]}.v{a}" for a in "xyz"]
    values = np.concatenate(parts, axis=1)
    if per_body_size:
        values /= body_size(motion)
    ee_idx, ee_names = end_effector_indices(motion)
    positions = P[:, ee_idx] if ee_idx else np.zeros((motion.n_frames, 0, 3))
    return FeatureView(values, names, positions, ee_names, motion.frame_rate)


def _turn(V: np.ndarray, angle: float, up: int) -> np.ndarray:
    """Vectors ``(..., 3)`` turned by ``angle`` (radians, counter-clockwise seen from above) about axis ``up``."""
    a, b = [k for k in range(3) if k != up]
    c, s = np.cos(angle), np.sin(angle)
    out = V.copy()
    out[..., b] = c * V[..., b] - s * V[..., a]
    out[..., a] = s * V[..., b] + c * V[..., a]
    return out


FEATURES_KEY = b"pdbv.features"


def features_to_table(view: FeatureView, metadata: dict | None = None):
    """A FeatureView as an Arrow table: ``frame``, ``time``, one column per DOF, and
    ``ee.<name>.x|y|z`` per end effector; names and frame rate in schema metadata."""
    import json

    import pyarrow as pa

    f = view.values.shape[0]
    cols = {"frame": np.arange(f, dtype=np.int32), "time": np.arange(f) / view.frame_rate}
    for k, name in enumerate(view.dof_names):
        cols[name] = view.values[:, k]
    for e, name in enumerate(view.end_effector_names):
        for a, axis in enumerate("xyz"):
            cols[f"ee.{name}.{axis}"] = view.end_effectors[:, e, a]
    meta = {"dof_names": list(view.dof_names), "end_effector_names": list(view.end_effector_names),
            "frame_rate": float(view.frame_rate), "metadata": metadata or {}}
    return pa.table(cols).replace_schema_metadata({FEATURES_KEY: json.dumps(meta).encode()})


def table_to_features(table) -> FeatureView:
    """Rebuild a FeatureView from :func:`features_to_table`'s table."""
    import json

    raw = (table.schema.metadata or {}).get(FEATURES_KEY)
    if raw is None:
        raise MotionError("not a pdbv features table: no 'pdbv.features' schema metadata")
    meta = json.loads(raw)
    values = np.column_stack([table.column(n).to_numpy() for n in meta["dof_names"]]) if meta["dof_names"] \
        else np.zeros((table.num_rows, 0))
    ee = np.stack([np.column_stack([table.column(f"ee.{n}.{a}").to_numpy() for a in "xyz"])
                   for n in meta["end_effector_names"]], axis=1) if meta["end_effector_names"] \
        else np.zeros((table.num_rows, 0, 3))
    return FeatureView(values, meta["dof_names"], ee, meta["end_effector_names"], meta["frame_rate"])


def canonical_joint_positions(motion: Motion) -> dict[str, np.ndarray]:
    """World positions (F, 3) by canonical joint name, for every joint that has one (joints
    of an unknown skeleton keep their names)."""
    pos = motion.joint_positions()
    return {canon: pos[:, k] for canon, k in _canonical_index(motion).items()}


def rotation_vectors_to_quaternions(v: np.ndarray) -> np.ndarray:
    """The inverse of :func:`exponential_map`: rotation vectors (..., 3) to quaternions (..., 4)."""
    v = np.asarray(v, dtype=np.float64)
    theta = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * theta
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(theta > 1e-12, np.sin(half) / np.where(theta > 1e-12, theta, 1.0), 0.5)
    return np.concatenate([v * scale, np.cos(half)], axis=-1)


def features_to_motion(values: np.ndarray, dof_names: Sequence[str], base: Motion, frame_rate: float | None = None
                       ) -> Motion:
    """A Motion on ``base``'s skeleton whose feature DOF take ``values`` (F, D).

    DOF ``"<joint>.rx|ry|rz"`` set that joint's rotation (exponential map); ``"<joint>.tx|ty|tz"``
    its translation. Joints not named keep ``base``'s first-frame pose, so an upper-body
    trajectory stands on the performer's own legs.
    """
    values = np.atleast_2d(np.asarray(values, dtype=np.float64))
    if values.shape[1] != len(dof_names):
        raise MotionError(f"{values.shape[1]} values per frame but {len(dof_names)} DOF names")
    sk = base.skeleton
    f = len(values)
    rotations = np.repeat(base.rotations[:1], f, axis=0)
    translations = np.repeat(base.translations[:1], f, axis=0)
    groups: dict[tuple[str, str], dict[str, int]] = {}
    for col, name in enumerate(dof_names):
        joint, _, comp = name.rpartition(".")
        if len(comp) != 2 or comp[0] not in "rt" or comp[1] not in "xyz":
            raise MotionError(f"not a feature DOF name: {name!r} (expected <joint>.rx or <joint>.tx)")
        groups.setdefault((joint, comp[0]), {})[comp[1]] = col
    for (joint, kind), cols in groups.items():
        k = sk.index(joint)
        if set(cols) != {"x", "y", "z"}:
            raise MotionError(f"joint {joint!r} needs all three of .{kind}x .{kind}y .{kind}z")
        vec = values[:, [cols["x"], cols["y"], cols["z"]]]
        if kind == "r":
            rotations[:, k] = rotation_vectors_to_quaternions(vec)
        else:
            translations[:, k] = vec
    meta = {k: v for k, v in base.metadata.items() if k in ("units", "skeleton_family", "canonical_names", "source")}
    meta["steps"] = ["built from feature values (exponential map) on the source skeleton"]
    return Motion(sk, continuous_quaternions(rotations), translations, frame_rate or base.frame_rate, meta)
