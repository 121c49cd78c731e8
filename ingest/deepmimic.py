"""DeepMimic reference clips (``pybullet_data/data/motions/humanoid3d_*.txt``) as Motions.

A clip is JSON: ``{"Loop": ..., "Frames": [[duration, root xyz (3), root quaternion
w,x,y,z (4), chest (4), neck (4), right_hip (4), right_knee (1), right_ankle (4),
right_shoulder (4), right_elbow (1), left_hip (4), left_knee (1), left_ankle (4),
left_shoulder (4), left_elbow (1)], ...]}`` = 44 numbers per frame. Quaternions are
scalar-first (converted to our scalar-last); knees and elbows are hinge angles in radians
about their joint's z axis. Positions are metres for the humanoid loaded with
``globalScaling=0.25``; Y is up.

The skeleton is read from ``humanoid/humanoid.urdf`` (joint origins x 0.25), so it is that
humanoid's exactly; fixed wrists are kept as joints without channels.
"""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET

import numpy as np

from .errors import DeepMimicError
from .motion import Motion, Skeleton, continuous_quaternions

URDF_SCALE = 0.25
# (joint, number of values in a frame) in frame order, after duration and root position.
LAYOUT = (
    ("root", 4), ("chest", 4), ("neck", 4),
    ("right_hip", 4), ("right_knee", 1), ("right_ankle", 4), ("right_shoulder", 4), ("right_elbow", 1),
    ("left_hip", 4), ("left_knee", 1), ("left_ankle", 4), ("left_shoulder", 4), ("left_elbow", 1),
)
FRAME_WIDTH = 1 + 3 + sum(n for _, n in LAYOUT)
JOINT_ORDER = (
    "root", "chest", "neck", "right_shoulder", "right_elbow", "right_wrist",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle",
)


def humanoid_urdf_path() -> str:
    """Path of pybullet_data's DeepMimic humanoid URDF."""
    import pybullet_data

    return os.path.join(pybullet_data.getDataPath(), "humanoid", "humanoid.urdf")


def humanoid_skeleton(urdf_path: str | None = None) -> Skeleton:
    """The DeepMimic humanoid as a Skeleton (metres, Y up, facing +x)."""
    path = urdf_path or humanoid_urdf_path()
    try:
        with open(path, "rb") as f:
            # pybullet_data's copy ends in a NUL byte, which XML parsers refuse.
            root = ET.fromstring(f.read().rstrip(b"\x00\r\n\t "))
    except (OSError, ET.ParseError) as exc:
        raise DeepMimicError(f"cannot read humanoid URDF: {exc}", source=path) from None
    parent_of, origin_of = {}, {}
    for joint in root.iter("joint"):
        child = joint.find("child").get("link")
        parent_of[child] = joint.find("parent").get("link")
        origin = joint.find("origin")
        xyz = origin.get("xyz") if origin is not None else "0 0 0"
        origin_of[child] = np.array([float(v) for v in xyz.split()]) * URDF_SCALE
    names = JOINT_ORDER
    parents, offsets, channels = [], [], []
    for name in names:
        if name == "root":
            parents.append(-1)
            offsets.append(np.zeros(3))
            channels.append(("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"))
            continue
        parent = parent_of.get(name)
        if parent not in names:
            raise DeepMimicError(f"URDF link {name!r} has unexpected parent {parent!r}", source=path)
        parents.append(names.index(parent))
        offsets.append(origin_of[name])
        if name.endswith("_wrist"):
            channels.append(())
        elif name.endswith(("_knee", "_elbow")):
            channels.append(("Zrotation",))
        else:
            channels.append(("Zrotation", "Yrotation", "Xrotation"))
    return Skeleton(tuple(names), np.array(parents), np.array(offsets), tuple(channels))


def parse_deepmimic(data: bytes | str, source: str = "<deepmimic>", skeleton: Skeleton | None = None) -> Motion:
    """Parse a DeepMimic humanoid3d clip into a Motion on :func:`humanoid_skeleton`."""
    try:
        doc = json.loads(data)
    except (ValueError, UnicodeDecodeError) as exc:
        line = getattr(exc, "lineno", None)
        raise DeepMimicError(f"not JSON: {exc}", source=source, line=line) from None
    frames = doc.get("Frames") if isinstance(doc, dict) else None
    if not isinstance(frames, list) or not frames:
        raise DeepMimicError("expected an object with a non-empty 'Frames' list", source=source)
    for i, row in enumerate(frames):
        if not isinstance(row, list) or len(row) != FRAME_WIDTH:
            raise DeepMimicError(
                f"frame {i}: expected {FRAME_WIDTH} numbers (humanoid3d layout), found "
                f"{len(row) if isinstance(row, list) else type(row).__name__}", source=source)
    try:
        values = np.array(frames, dtype=np.float64)
    except (TypeError, ValueError):
        raise DeepMimicError("frames must contain only numbers", source=source) from None
    if not np.isfinite(values).all():
        bad = int(np.argwhere(~np.isfinite(values))[0, 0])
        raise DeepMimicError(f"frame {bad}: non-finite value", source=source)
    sk = skeleton or humanoid_skeleton()
    f = len(values)
    durations = values[:, 0]
    positive = durations[:-1] if f > 1 else durations
    if np.any(positive <= 0):
        raise DeepMimicError("frame durations must be positive", source=source)
    rotations = np.zeros((f, sk.n_joints, 4))
    rotations[..., 3] = 1.0
    translations = np.broadcast_to(sk.offsets, (f, sk.n_joints, 3)).copy()
    translations[:, 0] = values[:, 1:4]
    col = 4
    for name, width in LAYOUT:
        k = sk.index(name)
        if width == 4:
            wxyz = values[:, col:col + 4]
            norms = np.linalg.norm(wxyz, axis=1, keepdims=True)
            if np.any(norms < 1e-6):
                raise DeepMimicError(f"zero quaternion for joint {name}", source=source)
            rotations[:, k] = np.concatenate([wxyz[:, 1:], wxyz[:, :1]], axis=1) / norms
        else:
            half = values[:, col] / 2.0
            rotations[:, k] = np.stack([np.zeros(f), np.zeros(f), np.sin(half), np.cos(half)], axis=1)
        col += width
    rate = 1.0 / float(np.median(positive))
    meta = {
        "source": source,
        "units": "m",
        "units_reason": "DeepMimic humanoid (globalScaling 0.25)",
        "frame_rate": rate,
        "loop": doc.get("Loop"),
        "skeleton_family": "deepmimic-humanoid",
        "up_axis": "y",
        "steps": [f"read DeepMimic clip ({f} frames); quaternions w,x,y,z -> x,y,z,w; hinge angles -> z rotations"],
    }
    return Motion(sk, continuous_quaternions(rotations), translations, rate, meta)


def read_deepmimic(path: str | os.PathLike) -> Motion:
    """Read a DeepMimic clip file."""
    with open(path, "rb") as f:
        return parse_deepmimic(f.read(), source=os.fspath(path))


def deepmimic_clips() -> dict[str, str]:
    """The humanoid3d clips that ship with pybullet_data: name -> path."""
    import pybullet_data

    folder = os.path.join(pybullet_data.getDataPath(), "data", "motions")
    return {
        name[len("humanoid3d_"):-4]: os.path.join(folder, name)
        for name in sorted(os.listdir(folder))
        if name.startswith("humanoid3d_") and name.endswith(".txt")
    }
