"""Imitation by the pybullet DeepMimic humanoid: kinematic replay and PD-servo tracking.

The humanoid is ``pybullet_data/humanoid/humanoid.urdf`` loaded with ``globalScaling=0.25``
(Y up, facing +x; spherical chest, neck, hips, ankles, shoulders; revolute knees and
elbows; fixed wrists). Everything runs in DIRECT mode (no display).

Modes (``TrackingParams.mode``):

- ``replay``: the reference is written into the joints each frame (kinematics only);
- ``pinned``: the torso is pinned to the reference root by a fixed constraint (the seed's
  Adonis setting) and the joints track with stable PD and reference velocities;
- ``free``: a floating base, optionally held up by a capped root-assist force (reported),
  with fall detection (root height, or a non-foot link touching the ground).

Gains and torque limits are named per joint, DeepMimic's values by default. The motion to
track must be on the humanoid's skeleton (a DeepMimic clip, or a motion retargeted to it).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from pdbv.ingest import Motion, exponential_map, quaternion, rotation_vectors_to_quaternions

from .errors import SynthesizeError

SPHERICAL = ("chest", "neck", "right_hip", "right_ankle", "right_shoulder", "left_hip", "left_ankle", "left_shoulder")
REVOLUTE = ("right_knee", "right_elbow", "left_knee", "left_elbow")
END_EFFECTORS = {"right_hand": "right_wrist", "left_hand": "left_wrist", "right_foot": "right_ankle",
                 "left_foot": "left_ankle", "head": "neck"}
FEET = ("right_ankle", "left_ankle")
# The URDF's link tree, child -> parent (the humanoid's links are named by the joint that
# moves them; the root link is the pelvis).
LINK_PARENTS = {"chest": "root", "neck": "chest",
                **{f"{side}_{child}": parent if parent in ("root", "chest") else f"{side}_{parent}"
                   for side in ("right", "left")
                   for child, parent in (("shoulder", "chest"), ("elbow", "shoulder"), ("wrist", "elbow"),
                                         ("hip", "root"), ("knee", "hip"), ("ankle", "knee"))}}
# DeepMimic humanoid3d gains (kp) and torque limits (N m). DeepMimic's own stable PD damps
# with kd = kp / 10; pybullet's STABLE_PD_CONTROL with that ratio holds even a static pose
# about 0.25 rad off at the chest whatever kp is (measured: the error follows the kd / kp
# ratio, not the velocity targets), so the default ratio here is the one that tracked every
# DeepMimic clip best in a scan of 1/10 .. 1/200 (benchmarks/README.md).
KD_RATIO = 0.01
KP = {"chest": 1000, "neck": 100, "right_hip": 500, "right_knee": 500, "right_ankle": 400, "right_shoulder": 400,
      "right_elbow": 300, "left_hip": 500, "left_knee": 500, "left_ankle": 400, "left_shoulder": 400, "left_elbow": 300}
MAX_FORCE = {"chest": 200, "neck": 50, "right_hip": 200, "right_knee": 150, "right_ankle": 90, "right_shoulder": 100,
             "right_elbow": 60, "left_hip": 200, "left_knee": 150, "left_ankle": 90, "left_shoulder": 100,
             "left_elbow": 60}


@dataclass
class TrackingParams:
    """How to track a motion.

    Attributes
    ----------
    mode : str
        ``replay``, ``pinned`` or ``free``.
    sim_rate : float
        Physics steps per second (a multiple of the motion's frame rate works best).
    kp, kd, max_force : dict
        Per-joint position gains, velocity gains (default ``kd_ratio * kp``) and torque limits.
    kd_ratio : float
        Velocity gain per unit position gain for joints not named in ``kd``.
    root_assist : float
        Free mode: the largest force (N) pulling the root toward the reference (0: none).
    assist_gain : float
        Free mode: N per metre of root error, before the cap.
    fall_height : float
        Free mode: a fall when the root is lower than this fraction of the reference's root
        height at that frame, or when a link other than a foot touches the ground while the
        reference holds that link higher than ``contact_margin`` (so a crawl is no fall).
    contact_margin : float
        Metres.
    filmstrip_frames : int
        Render this many evenly spaced frames with pybullet's TinyRenderer (headless).
    solver_iterations : int or None
        pybullet's constraint solver iterations; None: 8 when pinned (only the torso
        constraint and joint limits to solve: errors unchanged from 50, measured), else
        pybullet's default 50 (ground contacts need them).
    """

    mode: str = "pinned"
    sim_rate: float = 240.0
    kp: dict = field(default_factory=lambda: dict(KP))
    kd: dict = field(default_factory=dict)
    kd_ratio: float = KD_RATIO
    max_force: dict = field(default_factory=lambda: dict(MAX_FORCE))
    root_assist: float = 0.0
    assist_gain: float = 2000.0
    fall_height: float = 0.6
    contact_margin: float = 0.15
    filmstrip_frames: int = 0
    solver_iterations: int | None = None


@dataclass
class Rollout:
    """A tracking rollout: per frame states and the metrics."""

    times: np.ndarray
    joint_errors: np.ndarray          # (F, J) radians
    link_positions: np.ndarray        # (F, L, 3) world frames of the links, metres
    link_orientations: np.ndarray     # (F, L, 4)
    link_names: list
    reference_positions: np.ndarray   # (F, L, 3)
    root_positions: np.ndarray        # (F, 3)
    assist_forces: np.ndarray         # (F,)
    fell_at: float | None
    metrics: dict
    joint_names: list = field(default_factory=list)
    joint_quaternions: np.ndarray | None = None  # (F, len(SPHERICAL), 4)
    hinge_angles: np.ndarray | None = None       # (F, len(REVOLUTE))
    images: list = field(default_factory=list)   # (frame, RGB array) pairs


@contextmanager
def _c_stdout_discarded() -> Iterator[None]:
    """Discard what C code writes to file descriptor 1 meanwhile: pybullet's URDF importer
    prints a two-line warning per spherical joint of the DeepMimic humanoid (``b3Warning ...
    no axis element``, 16 lines) straight to stdout, where it would mix with a command's
    output or a pipe's data."""
    if sys.stdout is not None:
        sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no stdout at all: nothing to protect
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class Humanoid:
    """A pybullet DIRECT session with the plane and the DeepMimic humanoid."""

    def __init__(self, time_step: float = 1.0 / 240.0):
        import pybullet as pb
        import pybullet_data

        self.pb = pb
        self.client = pb.connect(pb.DIRECT)
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
        pb.setGravity(0, -9.8, 0, physicsClientId=self.client)
        pb.setTimeStep(time_step, physicsClientId=self.client)
        # The humanoid is Y-up: turn the Z-up plane to face +y.
        with _c_stdout_discarded():
            self.plane = pb.loadURDF("plane_implicit.urdf", [0, 0, 0], pb.getQuaternionFromEuler([-np.pi / 2, 0, 0]),
                                     useMaximalCoordinates=True, physicsClientId=self.client)
            self.body = pb.loadURDF("humanoid/humanoid.urdf", [0, 0.9, 0], globalScaling=0.25, useFixedBase=False,
                                    flags=pb.URDF_MAINTAIN_LINK_ORDER, physicsClientId=self.client)
        self.joints = {}
        for j in range(pb.getNumJoints(self.body, physicsClientId=self.client)):
            info = pb.getJointInfo(self.body, j, physicsClientId=self.client)
            self.joints[info[1].decode()] = j
        for j in self.joints.values():  # no default velocity motors fighting the controller
            pb.setJointMotorControl2(self.body, j, pb.POSITION_CONTROL, targetPosition=0, force=0,
                                     physicsClientId=self.client)
            pb.setJointMotorControlMultiDof(self.body, j, pb.POSITION_CONTROL, targetPosition=[0, 0, 0, 1],
                                            force=[0, 0, 0], physicsClientId=self.client)
        pb.changeDynamics(self.plane, -1, lateralFriction=0.9, physicsClientId=self.client)
        self._servo_ids = [self.joints[n] for n in (*SPHERICAL, *REVOLUTE)]
        self.constraint = None

    def close(self) -> None:
        self.pb.disconnect(self.client)

    def __enter__(self) -> Humanoid:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def render(self, target, width: int = 320, height: int = 320) -> np.ndarray:
        """An RGB image (H, W, 3) from pybullet's TinyRenderer (no display), looking at ``target``:
        the body coloured as the other pictures colour it (left limbs red, right blue, the
        trunk and head dark grey) on a plain light floor."""
        pb = self.pb
        if not getattr(self, "_coloured", False):
            pb.changeVisualShape(self.plane, -1, rgbaColor=[0.93, 0.93, 0.9, 1.0], textureUniqueId=-1,
                                 physicsClientId=self.client)
            for link in (-1, *self.joints.values()):
                name = next((n for n, j in self.joints.items() if j == link), "root")
                colour = ([0.84, 0.15, 0.16, 1.0] if name.startswith("left_") else
                          [0.12, 0.47, 0.71, 1.0] if name.startswith("right_") else [0.3, 0.3, 0.3, 1.0])
                pb.changeVisualShape(self.body, link, rgbaColor=colour, physicsClientId=self.client)
            self._coloured = True
        view = pb.computeViewMatrixFromYawPitchRoll(cameraTargetPosition=[float(target[0]), 0.8, float(target[2])],
                                                    distance=2.4, yaw=0, pitch=-10, roll=0, upAxisIndex=1)
        proj = pb.computeProjectionMatrixFOV(fov=50, aspect=width / height, nearVal=0.1, farVal=20)
        img = pb.getCameraImage(width, height, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=self.client)
        return np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))[:, :, :3]

    def set_pose(self, root_pos, root_quat, quats: dict, angles: dict) -> None:
        pb = self.pb
        pb.resetBasePositionAndOrientation(self.body, root_pos, root_quat, physicsClientId=self.client)
        for name, q in quats.items():
            pb.resetJointStateMultiDof(self.body, self.joints[name], list(q), [0, 0, 0], physicsClientId=self.client)
        for name, a in angles.items():
            pb.resetJointState(self.body, self.joints[name], float(a), 0.0, physicsClientId=self.client)

    def link_frames(self, names) -> tuple[np.ndarray, np.ndarray]:
        """World position and orientation of each named link frame (``root``: the base)."""
        base_p, base_o = self.pb.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        links = [self.joints[n] for n in names if n != "root"]
        states = self.pb.getLinkStates(self.body, links, computeForwardKinematics=True, physicsClientId=self.client)
        by_name = {n: (st[4], st[5]) for n, st in zip([n for n in names if n != "root"], states, strict=True)}
        by_name["root"] = (base_p, base_o)
        return np.array([by_name[n][0] for n in names]), np.array([by_name[n][1] for n in names])

    def joint_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Spherical joint quaternions (len(SPHERICAL), 4) and hinge angles (len(REVOLUTE),)."""
        states = self.pb.getJointStatesMultiDof(self.body, self._servo_ids, physicsClientId=self.client)
        return np.array([st[0] for st in states[:len(SPHERICAL)]]), np.array([st[0][0] for st in states[len(SPHERICAL):]])


def reference_pose(motion: Motion, k: int) -> tuple[np.ndarray, np.ndarray, dict, dict]:
    """Root position, root quaternion, spherical joint quaternions and hinge angles of frame k."""
    sk = motion.skeleton
    quats = {n: motion.rotations[k, sk.index(n)] for n in SPHERICAL}
    angles = dict(zip(REVOLUTE, _hinge_angles(motion, slice(k, k + 1))[0].tolist(), strict=True))
    return motion.translations[k, 0], motion.rotations[k, 0], quats, angles


def _hinge_angles(motion: Motion, frames: slice = slice(None)) -> np.ndarray:
    """Knee and elbow angles (F, len(REVOLUTE)): the rotation about each joint's z axis."""
    q = motion.rotations[frames][:, [motion.skeleton.index(n) for n in REVOLUTE]]
    return 2.0 * np.arctan2(q[..., 2], q[..., 3])


def _servo_plan(motion: Motion, substeps: int) -> list:
    """Per frame k >= 1, the servo targets of each physics step and the reference velocities.

    The targets interpolate from frame k-1 to k at every physics step, as DeepMimic does;
    the velocities are the spherical joints' child-frame rotation rates and the hinge rates.
    Built before the loop as plain lists: per-step numpy work would cost as much as the physics.
    """
    rate = motion.frame_rate
    q = motion.rotations[:, [motion.skeleton.index(n) for n in SPHERICAL]]
    a = _hinge_angles(motion)
    rel = quaternion.multiply(quaternion.conjugate(q[:-1]), q[1:])
    rel *= np.where(rel[..., 3:4] < 0, -1.0, 1.0)  # the short way round
    rv = exponential_map(rel)                        # (F-1, S, 3)
    us = (np.arange(substeps) + 1.0) / substeps
    q_all = quaternion.multiply(q[:-1, None], rotation_vectors_to_quaternions(rv[:, None] * us[None, :, None, None]))
    a_all = a[:-1, None] + us[None, :, None] * (a[1:] - a[:-1])[:, None]
    vel_sph = (rv * rate).tolist()
    vel_hinge = ((a[1:] - a[:-1]) * rate)[..., None].tolist()
    q_list, a_list = q_all.tolist(), a_all[..., None].tolist()
    return [([q_list[k][i] + a_list[k][i] for i in range(substeps)], vel_sph[k] + vel_hinge[k])
            for k in range(len(rv))]


def on_humanoid(motion: Motion) -> bool:
    """Whether ``motion`` is on the DeepMimic humanoid's skeleton (every joint it tracks)."""
    return not _missing_joints(motion)


def _missing_joints(motion: Motion) -> list[str]:
    names = set(motion.skeleton.names)
    return [n for n in ("root", *SPHERICAL, *REVOLUTE) if n not in names]


def _check_skeleton(motion: Motion) -> None:
    missing = _missing_joints(motion)
    if missing:
        raise SynthesizeError(
            f"the motion is not on the DeepMimic humanoid's skeleton (missing {missing[:4]}...): "
            "track DeepMimic clips, or retarget the motion first (synthesize.retarget.retarget_to_humanoid)")


_TRACKED = ["root", *SPHERICAL, *REVOLUTE, "right_wrist", "left_wrist"]


def track(motion: Motion, params: TrackingParams | None = None) -> Rollout:
    """Track ``motion`` (on the humanoid's skeleton) with the humanoid; see the module docstring."""
    params = params or TrackingParams()
    if params.mode not in ("replay", "pinned", "free"):
        raise SynthesizeError(f"mode must be replay, pinned or free, got {params.mode!r}")
    _check_skeleton(motion)
    substeps = max(1, int(round(params.sim_rate / motion.frame_rate)))
    n = motion.n_frames
    film = set(np.linspace(0, n - 1, params.filmstrip_frames).round().astype(int).tolist()) \
        if params.filmstrip_frames else set()
    record = _Record(n)
    with Humanoid(1.0 / (motion.frame_rate * substeps)) as h:
        _set_up(h, motion, params)
        falls = _FallDetector(h, motion, params) if params.mode == "free" else None
        wall0 = time.perf_counter()  # the real-time factor counts planning and simulation, not loading
        servo = _Servo(h, motion, params, substeps) if params.mode != "replay" else None
        for k in range(n):
            if k > 0 and servo is None:
                h.set_pose(*reference_pose(motion, k))
            elif k > 0:
                record.assist[k] = servo.step(k)
            record.positions[k], record.orientations[k] = h.link_frames(_TRACKED)
            record.joint_q[k], record.hinge[k] = h.joint_arrays()
            if k in film:
                record.images.append((k, h.render(record.positions[k, 0])))
            if falls is not None and record.fell_at is None and falls.fallen(k, record.positions[k, 0, 1]):
                record.fell_at = k / motion.frame_rate
        wall = time.perf_counter() - wall0
    return _rollout(motion, params, record, wall)


def _set_up(h: Humanoid, motion: Motion, params: TrackingParams) -> None:
    """The first reference pose, the solver, and in pinned mode the torso's constraint."""
    pb = h.pb
    root0, rq0, q0, a0 = reference_pose(motion, 0)
    h.set_pose(root0, rq0, q0, a0)
    iterations = params.solver_iterations or (8 if params.mode == "pinned" else 50)
    pb.setPhysicsEngineParameter(numSolverIterations=int(iterations), physicsClientId=h.client)
    if params.mode == "pinned":
        # Pinned, the body hangs in the reference's place: ground contacts would only fight
        # the constraint (the feet of a lunge push against a torso that cannot move).
        for link in [-1, *h.joints.values()]:
            pb.setCollisionFilterPair(h.body, h.plane, link, -1, 0, physicsClientId=h.client)
        h.constraint = pb.createConstraint(h.body, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0], list(root0),
                                           childFrameOrientation=list(rq0), physicsClientId=h.client)


@dataclass
class _Record:
    """What a rollout records per frame."""

    n: int
    images: list = field(default_factory=list)
    fell_at: float | None = None

    def __post_init__(self):
        self.joint_q = np.zeros((self.n, len(SPHERICAL), 4))
        self.hinge = np.zeros((self.n, len(REVOLUTE)))
        self.positions = np.zeros((self.n, len(_TRACKED), 3))
        self.orientations = np.zeros((self.n, len(_TRACKED), 4))
        self.assist = np.zeros(self.n)


class _Servo:
    """Stable-PD servos toward the reference, one motor call per physics step; in pinned mode
    the torso's constraint follows the reference, in free mode an optional root assist."""

    def __init__(self, h: Humanoid, motion: Motion, params: TrackingParams, substeps: int):
        self.h, self.params = h, params
        self.plan = _servo_plan(motion, substeps)
        kd = {nm: params.kd.get(nm, params.kp[nm] * params.kd_ratio) for nm in params.kp}
        self.kps = [float(params.kp[nm]) for nm in (*SPHERICAL, *REVOLUTE)]
        self.kds = [float(kd[nm]) for nm in (*SPHERICAL, *REVOLUTE)]
        self.forces = [[float(params.max_force[nm])] * 3 for nm in SPHERICAL] + \
                      [[float(params.max_force[nm])] for nm in REVOLUTE]
        self.ref_root = motion.translations[:, 0].tolist()
        self.ref_root_q = motion.rotations[:, 0].tolist()
        self.assisted = params.mode == "free" and params.root_assist > 0

    def step(self, k: int) -> float:
        """Simulate from frame k - 1 to frame k; the largest assist force applied (N)."""
        h, pb = self.h, self.h.pb
        targets_k, vels = self.plan[k - 1]
        if self.params.mode == "pinned":  # the torso goes where the reference's goes this frame
            pb.changeConstraint(h.constraint, self.ref_root[k], self.ref_root_q[k], maxForce=1e6,
                                physicsClientId=h.client)
        assist = 0.0
        for targets in targets_k:
            # Stable PD is computed from the state at each call: once per physics step.
            pb.setJointMotorControlMultiDofArray(h.body, h._servo_ids, pb.STABLE_PD_CONTROL, targetPositions=targets,
                                                 targetVelocities=vels, positionGains=self.kps,
                                                 velocityGains=self.kds, forces=self.forces, physicsClientId=h.client)
            if self.assisted:
                assist = max(assist, self._assist(k))
            pb.stepSimulation(physicsClientId=h.client)
        return assist

    def _assist(self, k: int) -> float:
        h, pb, cap = self.h, self.h.pb, self.params.root_assist
        base = np.array(pb.getBasePositionAndOrientation(h.body, physicsClientId=h.client)[0])
        f = self.params.assist_gain * (np.asarray(self.ref_root[k]) - base)
        norm = np.linalg.norm(f)
        if norm > cap:
            f *= cap / norm
        pb.applyExternalForce(h.body, -1, f.tolist(), base.tolist(), pb.WORLD_FRAME, physicsClientId=h.client)
        return float(np.linalg.norm(f))


class _FallDetector:
    """Free mode: the root sinks below ``fall_height`` of the reference's, or a link other
    than a foot touches the ground where the reference holds it above ``contact_margin``."""

    def __init__(self, h: Humanoid, motion: Motion, params: TrackingParams):
        self.h, self.motion, self.params = h, motion, params
        self.ref_world = motion.joint_positions()
        self.root_index = motion.skeleton.index("root")
        self.feet = {h.joints[f] for f in FEET}
        self.link_joint = {j: nm for nm, j in h.joints.items()}

    def _reference_height(self, k: int, link: int) -> float:
        name = self.link_joint.get(link, "root")
        idx = self.motion.skeleton.index(name) if name in self.motion.skeleton.names else 0
        return float(self.ref_world[k, idx, 1])

    def fallen(self, k: int, root_height: float) -> bool:
        if root_height < self.params.fall_height * self.ref_world[k, self.root_index, 1]:
            return True
        contacts = self.h.pb.getContactPoints(self.h.body, self.h.plane, physicsClientId=self.h.client)
        return any(c[3] not in self.feet and self._reference_height(k, c[3]) > self.params.contact_margin
                   for c in contacts)


def _rollout(motion: Motion, params: TrackingParams, record: _Record, wall: float) -> Rollout:
    """The rollout and its metrics: joint, end-effector and root errors against the reference."""
    sk = motion.skeleton
    ref = motion.joint_positions()[:, [sk.index(nm) for nm in _TRACKED]]
    roots = record.positions[:, 0]
    ref_q = motion.rotations[:, [sk.index(nm) for nm in SPHERICAL]]
    dots = np.clip(np.abs(np.einsum("fjc,fjc->fj", record.joint_q, ref_q)), 0.0, 1.0)
    hinge_err = np.abs((record.hinge - _hinge_angles(motion) + np.pi) % (2 * np.pi) - np.pi)
    errors = np.concatenate([2.0 * np.arccos(dots), hinge_err], axis=1)
    ee = [_TRACKED.index(v) for v in END_EFFECTORS.values()]
    ee_err = np.linalg.norm(record.positions[:, ee] - ref[:, ee], axis=-1)
    assist = record.assist
    metrics = {
        "mode": params.mode, "frames": int(motion.n_frames), "mean_joint_error_rad": float(errors.mean()),
        "max_joint_error_rad": float(errors.max()), "mean_end_effector_error_m": float(ee_err.mean()),
        "max_end_effector_error_m": float(ee_err.max()),
        "root_error_m": float(np.linalg.norm(roots - ref[:, 0], axis=1).mean()),
        "time_to_fall_s": record.fell_at, "mean_assist_force_n": float(assist.mean()),
        "max_assist_force_n": float(assist.max()),
        "real_time_factor": float(motion.duration / wall) if wall > 0 else None,
    }
    return Rollout(np.arange(motion.n_frames) / motion.frame_rate, errors, record.positions, record.orientations,
                   list(_TRACKED), ref, roots, assist, record.fell_at, metrics,
                   joint_names=[*SPHERICAL, *REVOLUTE], joint_quaternions=record.joint_q,
                   hinge_angles=record.hinge, images=record.images)


def tracked_motion(rollout: Rollout, reference: Motion) -> Motion:
    """The motion the humanoid actually performed, on the humanoid's skeleton (BVH-exportable)."""
    from pdbv.ingest import continuous_quaternions

    sk = reference.skeleton
    f = len(rollout.times)
    rotations = np.zeros((f, sk.n_joints, 4))
    rotations[..., 3] = 1.0
    translations = np.broadcast_to(sk.offsets, (f, sk.n_joints, 3)).copy()
    translations[:, 0] = rollout.root_positions
    rotations[:, 0] = rollout.link_orientations[:, rollout.link_names.index("root")]
    for i, name in enumerate(SPHERICAL):
        rotations[:, sk.index(name)] = rollout.joint_quaternions[:, i]
    for i, name in enumerate(REVOLUTE):
        half = rollout.hinge_angles[:, i] / 2.0
        rotations[:, sk.index(name), 2] = np.sin(half)
        rotations[:, sk.index(name), 3] = np.cos(half)
    meta = {k: v for k, v in reference.metadata.items() if k in ("units", "skeleton_family", "up_axis")}
    meta["steps"] = [f"tracked by the pybullet humanoid ({rollout.metrics['mode']})"]
    return Motion(sk, continuous_quaternions(rotations), translations, reference.frame_rate, meta)


def rollout_table(rollout: Rollout):
    """Per frame: time, each link frame's position and orientation, joint errors, assist force."""
    import pyarrow as pa

    cols = {"frame": np.arange(len(rollout.times), dtype=np.int32), "time": rollout.times}
    for li, name in enumerate(rollout.link_names):
        for a, axis in enumerate("xyz"):
            cols[f"{name}.p{axis}"] = rollout.link_positions[:, li, a]
        for a, axis in enumerate("xyzw"):
            cols[f"{name}.q{axis}"] = rollout.link_orientations[:, li, a]
    for ji, name in enumerate(rollout.joint_names):
        cols[f"{name}.error"] = rollout.joint_errors[:, ji]
    cols["assist_force"] = rollout.assist_forces
    return pa.table(cols)


# The simulation is Y-up (the DeepMimic humanoid's convention); Foxglove's 3D view, like
# ROS, is Z-up. Links are published in frame SIM_FRAME under a Z-up root WORLD_FRAME, turned
# +90 degrees about x (sim +y -> world +z), so the body stands upright with "world" as the
# display frame.
WORLD_FRAME, SIM_FRAME = "world", "simulation"
SIM_TO_WORLD = (float(np.sqrt(0.5)), 0.0, 0.0, float(np.sqrt(0.5)))  # x, y, z, w


def rollout_mcap(rollout: Rollout) -> bytes:
    """An MCAP file of foxglove.FrameTransform messages on topic ``/tf``: once, the Z-up
    ``world`` -> Y-up ``simulation`` frame; per frame, ``simulation`` -> every link. It
    opens upright in Foxglove's 3D panel."""
    import io

    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from google.protobuf.timestamp_pb2 import Timestamp
    from mcap_protobuf.writer import Writer

    buf = io.BytesIO()
    # zstd chunks (the writer's default): link transforms are floats that repeat little
    # from frame to frame, and zstd made the DeepMimic walk's rollout 3.1x smaller (27 vs 84 KB).
    with Writer(buf) as writer:
        for k, t in enumerate(rollout.times):
            ns = int(round(t * 1e9))
            stamp = Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)
            if k == 0:
                qx, qy, qz, qw = SIM_TO_WORLD
                writer.write_message("/tf", FrameTransform(
                    timestamp=stamp, parent_frame_id=WORLD_FRAME, child_frame_id=SIM_FRAME,
                    translation=Vector3(x=0.0, y=0.0, z=0.0), rotation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
                    log_time=ns, publish_time=ns)
            for li, name in enumerate(rollout.link_names):
                p = rollout.link_positions[k, li]
                q = rollout.link_orientations[k, li]
                msg = FrameTransform(timestamp=stamp, parent_frame_id=SIM_FRAME, child_frame_id=name,
                                     translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                                     rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))
                writer.write_message("/tf", msg, log_time=ns, publish_time=ns)
    return buf.getvalue()


def filmstrip_png(rollout: Rollout, title: str = "") -> bytes:
    """The rendered frames side by side, with their times, as PNG."""
    from pdbv.ingest.figures import png_bytes, pyplot

    plt = pyplot()
    if not rollout.images:
        raise SynthesizeError("no frames were rendered (set filmstrip_frames)")
    fig, axes = plt.subplots(1, len(rollout.images), figsize=(3.4 * len(rollout.images), 3.9), squeeze=False)
    for ax, (k, img) in zip(axes[0], rollout.images, strict=True):
        ax.imshow(img)
        ax.set_title(f"t = {rollout.times[k]:.2f} s", fontsize=9)
        ax.set_axis_off()
    fig.suptitle(f"{title}\nleft limbs red, right limbs blue", fontsize=10)
    fig.tight_layout()
    return png_bytes(fig, dpi=100)
