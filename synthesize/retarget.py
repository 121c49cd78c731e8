"""Retargeting any known skeleton's motion to the pybullet DeepMimic humanoid.

Position based, so rest poses do not matter (a T-pose CMU arm or a splayed Bandai leg
retargets like any other: the bind-pose problem of rotation-copying converters does not
arise). Per frame:

1. world positions of the source's canonical joints (``ingest.canonical_joint_positions``;
   dropped intermediate joints are already absorbed by forward kinematics), scaled by the
   ratio of the humanoid's leg length to the source's, with the root between the source's
   hip joints (the humanoid's hips sit level with its root);
2. link frames built from joint positions: the root from the hips line and the spine, the
   chest from the shoulders line and the neck, each limb's upper link with its long axis
   along the bone and its hinge axis normal to the limb's bending plane (signed to agree with
   the parent's right side, falling back to that side when the limb is straight);
3. local rotations relative to the parent link; knee and elbow hinge angles about their z
   axes from the lower bone's direction in the upper link's frame (knees flex negative,
   elbows positive, as the humanoid's joints do);
4. grounding: the humanoid's own lowest ankles (5th percentile) at its standing ankle height.

Inputs and outputs are Motions; :func:`retarget_metrics` measures the result.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pdbv.ingest import Motion, canonical_joint_positions, continuous_quaternions
from pdbv.ingest.deepmimic import humanoid_skeleton

from .errors import SynthesizeError

STANDING_ANKLE_HEIGHT = 0.053  # metres: the DeepMimic walk's lowest ankle height


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12)


def _frame(y: np.ndarray, z_hint: np.ndarray) -> np.ndarray:
    """Rotation matrices (F, 3, 3) with columns x, y, z: y along ``y``, z as close to ``z_hint``
    as orthogonality allows, x = y cross z."""
    y = _unit(y)
    z = _unit(z_hint - np.sum(z_hint * y, axis=-1, keepdims=True) * y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def _limb(upper: np.ndarray, lower: np.ndarray, side: np.ndarray):
    """World frames of an upper limb link and its hinge angle (F,).

    ``upper``: bone from the joint to the hinge; ``lower``: from the hinge to the end;
    ``side``: the parent's right axis. The hinge axis is the bending plane's normal, signed
    to stay continuous from frame to frame (first: to agree with ``side``); where the limb is
    nearly straight and the plane is undefined, the previous axis (or ``side``) is kept.
    """
    bend = np.cross(upper, lower)
    strength = np.linalg.norm(bend, axis=-1) / np.maximum(
        np.linalg.norm(upper, axis=-1) * np.linalg.norm(lower, axis=-1), 1e-12)
    axis = _unit(bend)
    z = np.empty_like(axis)
    prev = None
    for t in range(len(axis)):
        reference = side[t] if prev is None else prev
        if strength[t] > 0.05:
            cand = axis[t] if np.dot(axis[t], reference) >= 0 else -axis[t]
        else:
            cand = reference
        z[t] = cand
        prev = cand
    frame = _frame(-upper, z)  # the humanoid's limbs hang along -y at rest
    local = np.einsum("fji,fj->fi", frame, _unit(lower))
    angle = np.unwrap(np.arctan2(local[:, 0], -local[:, 1]))  # no 2 pi jumps for the servos to chase
    return frame, angle


def retarget_to_humanoid(motion: Motion, positions: dict | None = None) -> Motion:
    """The motion on the humanoid's skeleton (root position in metres, local rotations).

    ``positions`` (canonical joint name -> (F, 3) metres) replaces the motion's own canonical
    joints, for a skeleton without canonical names (a captured model labelled elsewhere)."""
    pos = canonical_joint_positions(motion) if positions is None else positions
    need = ["pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
            "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "neck"]
    missing = [n for n in need if n not in pos]
    if missing:
        raise SynthesizeError(f"cannot retarget: the skeleton lacks canonical joints {missing} "
                              "(known skeletons: CMU 31-joint, Bandai Namco 22-joint, IClone CMU, DeepMimic)")
    # The chest joint the humanoid's chest link starts from: one clearly below the neck
    # (CMU's Chest2 can sit on top of its lowerneck).
    candidates = [n for n in ("chest", "chest2", "spine") if n in pos
                  and np.mean(np.linalg.norm(pos["neck"] - pos[n], axis=1)) > 0.05]
    if not candidates:
        raise SynthesizeError("cannot retarget: no chest or spine joint below the neck")
    chest_src = pos[candidates[0]]
    hum = humanoid_skeleton()
    off = {n: hum.offsets[hum.index(n)] for n in hum.names}
    leg_h = np.linalg.norm(off["left_knee"]) + np.linalg.norm(off["left_ankle"])
    leg_s = np.mean(np.linalg.norm(pos["left_knee"] - pos["left_hip"], axis=1)
                    + np.linalg.norm(pos["left_ankle"] - pos["left_knee"], axis=1))
    scale = leg_h / max(leg_s, 1e-9)
    P = {k: v * scale for k, v in pos.items()}
    chest_p = chest_src * scale
    f = motion.n_frames
    # The humanoid's hip joints sit level with its root: put the root between the source's hips.
    hips_mid = 0.5 * (P["left_hip"] + P["right_hip"])
    right = P["right_hip"] - P["left_hip"]
    root = _frame(chest_p - hips_mid, right)
    shoulders = P["right_shoulder"] - P["left_shoulder"]
    chest = _frame(P["neck"] - chest_p, shoulders)
    neck = _frame(P["head"] - P["neck"], shoulders) if "head" in P else chest
    world = {"root": root, "chest": chest, "neck": neck}
    hinge = {}
    for side in ("right", "left"):
        thigh = P[f"{side}_knee"] - P[f"{side}_hip"]
        shin = P[f"{side}_ankle"] - P[f"{side}_knee"]
        world[f"{side}_hip"], hinge[f"{side}_knee"] = _limb(thigh, shin, root[:, :, 2])
        knee = world[f"{side}_hip"] @ _rz(hinge[f"{side}_knee"])
        world[f"{side}_knee"] = knee
        if f"{side}_toe" in P:
            foot = P[f"{side}_toe"] - P[f"{side}_ankle"]
            world[f"{side}_ankle"] = _ankle_frame(knee, foot)
        else:
            world[f"{side}_ankle"] = knee
        upper = P[f"{side}_elbow"] - P[f"{side}_shoulder"]
        fore = P[f"{side}_wrist"] - P[f"{side}_elbow"]
        world[f"{side}_shoulder"], hinge[f"{side}_elbow"] = _limb(upper, fore, chest[:, :, 2])
        world[f"{side}_elbow"] = world[f"{side}_shoulder"] @ _rz(hinge[f"{side}_elbow"])
    rotations = np.zeros((f, hum.n_joints, 4))
    rotations[..., 3] = 1.0
    for k, name in enumerate(hum.names):
        if name in hinge:
            half = hinge[name] / 2.0
            rotations[:, k, 2], rotations[:, k, 3] = np.sin(half), np.cos(half)
            continue
        if name not in world:
            continue  # the fixed wrists
        parent = hum.names[hum.parents[k]] if hum.parents[k] >= 0 else None
        local = world[name] if parent is None else np.swapaxes(world[parent], 1, 2) @ world[name]
        rotations[:, k] = Rotation.from_matrix(local).as_quat()
    translations = np.broadcast_to(hum.offsets, (f, hum.n_joints, 3)).copy()
    translations[:, 0] = hips_mid
    rotations = continuous_quaternions(rotations)
    # Grounding: the humanoid's own lowest ankles (5th percentile) at its standing ankle height.
    ankles = Motion(hum, rotations, translations, motion.frame_rate).joint_positions()[
        :, [hum.index("left_ankle"), hum.index("right_ankle")], 1]
    lift = STANDING_ANKLE_HEIGHT - float(np.percentile(ankles, 5))
    translations[:, 0, 1] += lift
    meta = {"units": "m", "skeleton_family": "deepmimic-humanoid", "up_axis": "y",
            "retargeted_from": motion.metadata.get("skeleton_family"), "retarget_scale": float(scale),
            "retarget_lift_m": lift,
            "steps": [*motion.metadata.get("steps", []),
                      f"retargeted to the DeepMimic humanoid (scale {scale:.4f}, lift {lift:.3f} m)"]}
    return Motion(hum, rotations, translations, motion.frame_rate, meta)


def _rz(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    m = np.zeros((len(angle), 3, 3))
    m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1], m[:, 2, 2] = c, -s, s, c, 1.0
    return m


def _ankle_frame(knee: np.ndarray, foot: np.ndarray) -> np.ndarray:
    """The ankle link's frame: x along the foot (heel to toe), z near the knee's hinge axis."""
    x = _unit(foot - np.sum(foot * knee[:, :, 2], axis=-1, keepdims=True) * knee[:, :, 2])
    z = _unit(np.cross(x, np.cross(knee[:, :, 2], x)))
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def retarget_metrics(source: Motion, retargeted: Motion, positions: dict | None = None) -> dict:
    """Joint-position error against the scaled, grounded source; foot heights; foot sliding."""
    pos = canonical_joint_positions(source) if positions is None else positions
    scale = retargeted.metadata["retarget_scale"]
    lift = retargeted.metadata["retarget_lift_m"]
    out = retargeted.joint_positions()
    names = ["left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_shoulder",
             "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist"]
    errs = {}
    for n in names:
        src = pos[n] * scale + np.array([0.0, lift, 0.0])
        errs[n] = np.linalg.norm(out[:, retargeted.skeleton.index(n)] - src, axis=1)
    legs = np.concatenate([errs[n] for n in names[:6]])
    arms = np.concatenate([errs[n] for n in names[6:]])
    ankles = out[:, [retargeted.skeleton.index("left_ankle"), retargeted.skeleton.index("right_ankle")]]
    heights = ankles[:, :, 1]
    speed = np.linalg.norm(np.diff(ankles[:, :, [0, 2]], axis=0), axis=-1) * retargeted.frame_rate
    low = heights[1:] < np.percentile(heights, 20)
    return {
        "leg_joint_error_mean_m": float(legs.mean()), "leg_joint_error_max_m": float(legs.max()),
        "arm_joint_error_mean_m": float(arms.mean()), "arm_joint_error_max_m": float(arms.max()),
        "foot_height_p5_m": float(np.percentile(heights, 5)), "foot_height_p50_m": float(np.percentile(heights, 50)),
        "foot_height_p95_m": float(np.percentile(heights, 95)),
        "foot_sliding_m_per_s": float(speed[low].mean()) if low.any() else 0.0,
    }
