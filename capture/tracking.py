"""Model-based tracking: the derived kinematic model fitted to every frame's volume.

NSS (:mod:`capture.nss`) finds a body's limbs only where the volume shows them apart; where a
forearm lies on the trunk or the shanks touch, the volume is one piece and the per-frame
skeleton curve loses the limb. Here a body model built from the frames that do show the
limbs is instead fitted to each frame's volume, starting from the neighbouring frame's pose,
so that a touching limb is followed through the contact (the approach of Mikic et al. 2003
and Kehl and Van Gool 2006, see benchmarks/README.md):

- The model is a tree of capsules over human joints (pelvis, chest, neck, head, hips, knees,
  ankles, shoulders, elbows, wrists) and the tips of the head, hands and feet, the shoulders
  and hips braced rigid to the chest (:func:`acquire_model`): an adult's standing
  proportions at the height the volume shows, with the arms' length and the shoulders'
  width those whose capsules stay inside the volumes of a few frames where NSS finds the
  five limbs (their leaves name the tips), fitted first to one of those. Where NSS finds
  five limbs in no frame (a take at rest, its arms on the trunk), the frames that show the
  head and feet stand in for them, the unseen hands not pulled and the body facing along
  the chest's widest axis; where not even those, the most upright volume starts it. Each
  arm's elbow is then tried turned about its shoulder-wrist line (:func:`turn_elbows`): a
  folded arm's elbow settles on either side of that line as readily.
- A pose is the joints' positions (J, 3). Its cost, minimised by MINPACK's
  Levenberg-Marquardt (:func:`~capture.levenberg_marquardt.levenberg_marquardt`, on normal
  equations summed from the Jacobian in closed form), sums five kinds of residual: each
  (thinned) voxel's distance outside the model's surface (the model must explain the
  volume, as Kehl and Van Gool's voxel-to-surface term); each of a few points
  along every bone's axis its distance to the nearest occupied voxel (the model must lie in
  the volume, as a silhouette-consistency term does); each bone's length against the
  model's (a soft rigid skeleton); and each joint's displacement from the previous frame's
  pose (a smoothness prior: a limb that the volume no longer tells apart stays where the
  volume last showed it, and moves with the body); and a joint limit on the trunk's twist
  (:func:`trunk_twist`; nil within ``max_trunk_twist``): nothing else keeps the pelvis from
  turning half round under the shoulders, the legs' labels then exchanged against the arms'
  while the volume fits as well. Each fit starts from, and is held near,
  the previous pose carried along by the volume's horizontal shift between the frames: at
  15 frames a second a walker moves about 10 cm, and a shank started that far behind takes
  the other foot's place.
- Tracking runs forwards from the model's first frame and backwards before it. A frame whose
  fit is not close (residual above ``restart_ratio`` times the first pose's) is fitted again
  from the previous pose carried on at its velocity and from it with the legs exchanged
  (:func:`_retry_poor`: a running leg moves further in a frame than a fit from where it was
  follows), and with its tips pulled to that frame's NSS leaves where NSS finds five (matched to the
  tracked tips, so left stays left), once so and once with the two feet's leaves exchanged
  (kept only where it fits clearly better, ``exchange_margin``), and keeps the restart where
  it beats the tracked fit and the retries; ``initialised`` records which. A hand then bent
  back on its forearm past ``max_hand_bend`` is fitted again from straight
  (:func:`straighten_hands`). A leg the previous pose left behind
  lies closer to the other foot than to its own, so matching by distance alone gives both
  legs one foot, or each the other's; which foot is which is then the volume's to say. The
  restarts are judged by the residual because it tells: fitted from the true pose, every
  frame of a walk sits at a fifth of a voxel, the tracking's lost frames at 0.3-1
  (benchmarks/README.md). A poor fit (above ``reinit_residual``) is repaired further: the
  frames the tracking drifted through to reach a restart are tracked back from it; a frame
  still poor after both passes is fitted once more with the tips NSS does show (three or
  four) pulled to their leaves. NSS runs only on the frames that need it.

Pure compute over arrays: occupied voxel centres in, positions and a :class:`~ingest.Motion` out.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pdbv.ingest import Motion, Skeleton, continuous_quaternions

from .errors import CaptureError
from .levenberg_marquardt import levenberg_marquardt

# The tracked model: joint -> parent (a tree over canonical joint names, tips as ``*_end``).
MODEL_PARENTS: dict[str, str | None] = {
    "pelvis": None, "chest": "pelvis", "neck": "chest", "head": "neck", "head_end": "head",
    **{f"{s}_{j}": f"{s}_{p}" if p else "pelvis" for s in ("left", "right")
       for j, p in (("hip", None), ("knee", "hip"), ("ankle", "knee"), ("ankle_end", "ankle"))},
    **{f"{s}_{j}": f"{s}_{p}" if p else "neck" for s in ("left", "right")
       for j, p in (("shoulder", None), ("elbow", "shoulder"), ("wrist", "elbow"), ("wrist_end", "wrist"))},
}
MODEL_JOINTS = tuple(MODEL_PARENTS)
# Distances held besides the bones, so that the shoulders with the neck and chest, and the hips
# with the pelvis and chest, are rigid bodies (every distance among four points): the spine
# bends at the chest, and nothing lifts a shoulder off the trunk.
BRACES = (("left_shoulder", "right_shoulder"), ("left_shoulder", "chest"), ("right_shoulder", "chest"),
          ("left_hip", "right_hip"), ("left_hip", "chest"), ("right_hip", "chest"))
TIPS = ("head_end", "left_wrist_end", "right_wrist_end", "left_ankle_end", "right_ankle_end")
# The arm's bones, by the joint each ends at: the ones the size search scales.
ARM_BONES = ("elbow", "wrist", "wrist_end")


@dataclass
class VolumeTrackingParams:
    """How the model is fitted to each frame.

    Attributes
    ----------
    max_points : int
        Voxels per frame in the volume term (thinned by averaging in cells).
    samples_per_bone : int
        Points along each bone's axis in the inside term.
    volume_weight, inside_weight : float
        Weights of the two data terms, per point (metres), each as if it had ``max_points``.
    length_weight : float
        Weight of a bone's or brace's length error (per metre).
    smooth_weight : float
        Weight of a joint's displacement from the previous frame (per metre). Chosen leaving
        one take out of five (benchmarks/README.md): 1 for four held-out takes, 0.3 for one.
    reinit_residual : float
        A frame whose fit residual exceeds this many voxel sizes is poorly fitted: the frames
        before a restart are tracked back from it, and after tracking it is fitted again from
        the limbs NSS does show (the pose rate counts the frames at most this).
    restart_ratio : float
        A frame whose fit residual exceeds this many times the first pose's (the model's
        first frame, fitted from NSS's five leaves) is fitted again from NSS's five leaves,
        if it shows five (each costs an NSS fit). On the walk of ../shared/data the first
        pose fits at 0.25 voxels, every frame fitted from its true pose at 0.15-0.25, and
        the frames the tracking lost at 0.3-0.96 (benchmarks/README.md). A ratio, not a
        number of voxels, because what a fit can reach differs by take (0.2 voxels on that
        walk, 0.4 on the byebye); chosen on 24 takes against fixed 0.3, 0.4 and 0.55 voxels.
    exchange_margin : float
        A restart keeps the feet's leaves exchanged only where that fit's residual is below
        this many times the matched fit's: with a kicking leg in the air the exchanged
        reading can fit a frame marginally better and be wrong (the kick from frame 0: two
        label swaps at 1.0, none at 0.85, the one other value tried; benchmarks/README.md).
    max_evaluations : int
        Cost evaluations per fit.
    tip_weight : float
        Weight of the pull of the model's tips to NSS's leaves when a pose is initialised.
    model_frames : int
        Frames with five limbs found by NSS whose median height the model takes.
    search_frames : int
        Frames, spread over the take, NSS looks at for those (each costs an NSS fit).
    size_frames : int
        Of those frames, how many the search for the body's sizes fits (:func:`choose_sizes`);
        0 keeps the adult proportions. Six against three: 90.3 against 93.6 mm on 24 takes
        under four equally valid inputs, better on each, for 1.7 times the harness's tracking
        time (benchmarks/README.md).
    size_points : int
        Voxels per frame in that search's fits (``max_points`` for it; fewer, for speed).
    size_evaluations : int
        Cost evaluations per fit in that search (15 and 20 chose worse sizes than 40).
    arm_scales, shoulder_scales, trunk_scales : tuple of float
        The arms' lengths, the shoulders' width and the spine's length from the pelvis to the
        chest the search tries, as multiples of the proportions'.
    size_start_arm : float
        The arm scale at which the shoulder width is chosen first (then the arms at that width).
    size_rounds : int
        Rounds of that coordinate search at most: after the first, each reads the width, the
        arms and the trunk again at the others' last choice, among the last value and the
        grid's values either side, until none changes. Up to 3 against 1: 85.1 against 88.1
        mm on 24 takes under four inputs; the whole grid again in each round gave 86.4 for
        more fits (benchmarks/README.md).
    partial_leaves : int
        A frame still poorly fitted after tracking is fitted again with its tips pulled to
        NSS's leaves if its curve has at least this many (and fewer than five).
    follow_volume : bool
        Carry the previous pose by the volume's horizontal shift (the centroid of its
        voxels) before each fit. Measured on 11 takes from frame 0 (benchmarks/README.md).
    elbow_turns : tuple of float
        Degrees by which :func:`turn_elbows` turns each elbow about its shoulder-wrist line
        at the first pose; empty to skip.
    max_trunk_twist : float
        Degrees between the hips' line and the shoulders' line (:func:`trunk_twist`): a joint
        limit. Past it a pose fitted from NSS's leaves is fitted again with its feet's labels
        exchanged (:func:`_start_pose`), and every fit's cost holds the trunk back from it.
        At most 54 in the 181 takes of ../shared/data; 60 and 90 tried (benchmarks/README.md).
    twist_weight : float
        Weight of that limit in the cost: of the cosine's shortfall past it.
    retry_moving : bool
        Fit a poorly fitted frame (past ``restart_ratio``) again from the pose carried on at
        the last frame's velocity (constant velocity; the volume's shift already carried),
        kept where its residual is lower. At 15 frames a second a running ankle moves up to 0.4 m
        a frame, 0.25 m of it against the volume's centre (the dash and runs of ../shared/data),
        and a fit from where it was can settle on the other leg's voxels.
    retry_legs_exchanged : bool
        Fit a poorly fitted frame again, too, from the pose with the knees, ankles and feet of
        the two legs exchanged (:func:`exchanged_legs`): a leg swinging through past the other
        is followed by the wrong one. With both: 85.1 -> 79.6 mm on 24 takes under four
        inputs, better on each (benchmarks/README.md). Either way NSS's five-leaf restart is
        still tried on a frame whose first fit was poor, and the best of all is kept.
    max_hand_bend : float
        Degrees a hand may bend on its forearm: past it, after a frame's fit, the hand is
        fitted again from straight (:func:`straighten_hands`); 180 never. At most 70 in 180 of
        the 181 takes of ../shared/data. As a limit in every fit's cost instead (90 and 120): 82.4
        and 84.4 mm against 79.6 on 24 takes under four inputs; as this retry 79.4, and tips
        97.7 -> 93.3 mm, better on each input (benchmarks/README.md).
    """

    max_points: int = 1500
    samples_per_bone: int = 5
    volume_weight: float = 1.0
    inside_weight: float = 1.0
    length_weight: float = 30.0
    smooth_weight: float = 1.0
    reinit_residual: float = 1.5
    restart_ratio: float = 1.3
    exchange_margin: float = 0.85
    max_evaluations: int = 40
    tip_weight: float = 10.0
    model_frames: int = 6
    search_frames: int = 30
    size_frames: int = 6
    size_points: int = 600
    size_evaluations: int = 40
    arm_scales: tuple[float, ...] = (0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2)
    shoulder_scales: tuple[float, ...] = (0.6, 0.8, 1.0, 1.2)
    size_start_arm: float = 0.8
    size_rounds: int = 3
    trunk_scales: tuple[float, ...] = (0.6, 0.7, 0.8, 0.9, 1.0, 1.1)
    partial_leaves: int = 3
    follow_volume: bool = True
    elbow_turns: tuple[float, ...] = (90.0, 180.0, 270.0)
    max_trunk_twist: float = 60.0
    twist_weight: float = 10.0
    retry_moving: bool = True
    retry_legs_exchanged: bool = True
    max_hand_bend: float = 90.0


@dataclass
class BodyModel:
    """The tracked model: joints, bones and their capsules.

    Attributes
    ----------
    joints : tuple of str
        Joint names (``MODEL_JOINTS``).
    parents : ndarray (J,) int
        Parent joint, -1 for the root (the pelvis).
    lengths : ndarray (J,)
        Length of the bone ending at each joint, metres (0 for the root).
    radii : ndarray (J,)
        Radius of that bone's capsule, metres (0 for the root).
    height : float
        The body's standing height, metres.
    braces : ndarray (P, 2) int
        Joint pairs held at a fixed distance besides the bones (``BRACES``: the shoulders and
        hips rigid with the chest).
    brace_lengths : ndarray (P,)
        Their distances, metres.
    """

    joints: tuple
    parents: np.ndarray
    lengths: np.ndarray
    radii: np.ndarray
    height: float
    braces: np.ndarray
    brace_lengths: np.ndarray

    def pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every pair of joints held at a distance (the bones, then the braces): (P,) each end, (P,) lengths."""
        bones = self.bones
        return (np.concatenate([self.parents[bones], self.braces[:, 0]]), np.concatenate([bones, self.braces[:, 1]]),
                np.concatenate([self.lengths[bones], self.brace_lengths]))

    @property
    def bones(self) -> np.ndarray:
        """Child joints of the bones (every joint but the root)."""
        return np.flatnonzero(self.parents >= 0)

    @property
    def arm_length(self) -> float:
        """Shoulder joint to fingertip along the left arm's bones, metres."""
        return float(sum(self.lengths[self.joints.index(f"left_{b}")] for b in ARM_BONES))

    @property
    def trunk_length(self) -> float:
        """The spine from the pelvis to the chest, metres."""
        return float(self.lengths[self.joints.index("chest")])

    @property
    def shoulder_width(self) -> float:
        """Distance between the shoulder joints, metres."""
        a, b = self.joints.index("left_shoulder"), self.joints.index("right_shoulder")
        return float(next(L for (i, j), L in zip(self.braces.tolist(), self.brace_lengths, strict=True)
                          if {i, j} == {a, b}))


@dataclass
class VolumeTrack:
    """The result of tracking a take.

    Attributes
    ----------
    positions : ndarray (F, J, 3)
        Joint positions per frame, metres, in ``model.joints`` order.
    residual : ndarray (F,)
        Fit residual per frame, metres: the root mean square of the voxels' distances
        outside the model and of the model's axis points outside the volume.
    initialised : ndarray (F,) bool
        True where the frame's pose was (re)initialised from NSS, False where it was tracked.
    model : BodyModel
    """

    positions: np.ndarray
    residual: np.ndarray
    initialised: np.ndarray
    model: BodyModel

    def joint_positions(self) -> dict[str, np.ndarray]:
        """Joint name -> (F, 3)."""
        return {name: self.positions[:, j] for j, name in enumerate(self.model.joints)}


# A capsule's radius as a fraction of the body's height, by the joint its bone ends at: an
# adult's girths over 2 pi at 1.7 m (trunk 0.14 m, neck 0.12, thigh 0.08, shank 0.055, upper
# arm 0.05, forearm 0.04, hand 0.034, foot 0.037, head 0.094).
CAPSULE_RADII = {"chest": 0.08, "neck": 0.07, "head": 0.03, "head_end": 0.055, "hip": 0.05, "knee": 0.045,
                "ankle": 0.032, "ankle_end": 0.022, "shoulder": 0.035, "elbow": 0.03, "wrist": 0.025,
                "wrist_end": 0.02}


# Where each joint centre sits in a standing adult, as fractions of the body's height: (to
# the left, up from the floor, forward). Heights from Drillis and Contini's segment
# proportions (1966, as drawn in Winter, "Biomechanics and Motor Control of Human Movement",
# fig. 4.1): hip 0.530, knee 0.285, ankle 0.039, shoulder 0.818, chin 0.870, elbow 0.630,
# wrist 0.485, fingertip 0.377, foot 0.152, chest at the nipples 0.720. Widths are joint
# centres, not the body's breadth: hip joint centres about 0.1 H apart (their breadth is
# 0.191 H), shoulder joints about 0.2 H (biacromial 0.259 H). The head's tip joint is its
# capsule's axis end, a head's radius below the crown, so that its surface reaches the crown
# and no higher. The model keeps these proportions at the height the volume shows
# (:func:`acquire_model` says why).
STANDING = {
    "pelvis": (0.0, 0.530, 0.0), "chest": (0.0, 0.720, 0.0), "neck": (0.0, 0.818, 0.0),
    "head": (0.0, 0.870, 0.0), "head_end": (0.0, 1.0 - CAPSULE_RADII["head_end"], 0.0),
    **{f"{s}_{j}": (sign * w, h, f) for s, sign in (("left", 1.0), ("right", -1.0))
       for j, w, h, f in (("hip", 0.05, 0.530, 0.0), ("knee", 0.05, 0.285, 0.0), ("ankle", 0.05, 0.039, 0.0),
                          ("ankle_end", 0.05, 0.0, 0.11), ("shoulder", 0.1, 0.818, 0.0),
                          ("elbow", 0.1, 0.630, 0.0), ("wrist", 0.1, 0.485, 0.0),
                          ("wrist_end", 0.1, 0.377, 0.0))},
}


def standing_pose(height: float, floor: np.ndarray, left: np.ndarray, up_axis: int = 1) -> np.ndarray:
    """The model's joints (J, 3) standing upright on ``floor`` (3,), facing ``left x up``."""
    up = np.eye(3)[up_axis]
    left = np.asarray(left, dtype=np.float64) - (np.asarray(left) @ up) * up
    left /= max(np.linalg.norm(left), 1e-12)
    forward = np.cross(left, up)
    return np.array([floor + height * (a * left + b * up + c * forward) for a, b, c in
                     (STANDING[j] for j in MODEL_JOINTS)])


# Each tip's limb, by the joint it hangs from.
TIP_BASES = {"head_end": "neck", **{f"{s}_{t}_end": f"{s}_{b}" for s in ("left", "right")
                                     for t, b in (("wrist", "shoulder"), ("ankle", "hip"))}}


def tip_targets(model: BodyModel, pose: np.ndarray, tip_index: np.ndarray, leaves: np.ndarray) -> np.ndarray:
    """Where NSS's leaves (k, 3) put the tip joints ``tip_index`` (k,): each leaf moved its
    tip capsule's radius towards its limb's base (``TIP_BASES``) in ``pose`` (J, 3). A leaf
    lies on the body's surface (its last shell's points) and a tip joint, a capsule's axis
    end, a radius inside it: pulled to the leaf itself, the head's capsule stands 9 cm above
    the body (benchmarks/README.md, session 28)."""
    base = np.array([model.joints.index(TIP_BASES[model.joints[j]]) for j in tip_index], dtype=int)
    inward = pose[base] - leaves
    inward /= np.maximum(np.linalg.norm(inward, axis=1), 1e-12)[:, None]
    return leaves + model.radii[tip_index][:, None] * inward


def _thin(points: np.ndarray, max_points: int) -> np.ndarray:
    from .nss import thin_points

    points = np.asarray(points, dtype=np.float64)
    return points if len(points) <= max_points else thin_points(points, max_points)[0]


def _surface_terms(P: np.ndarray, A: np.ndarray, B: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per point and bone (N, S): the distance outside the capsule's surface (bones A -> B,
    (S, 3) each, of ``radii`` (S,)) and the axis parameter u of the nearest axis point."""
    AB = B - A
    L2 = np.maximum((AB * AB).sum(axis=1), 1e-12)
    # |P - A - u AB|^2 expanded into products of P with A and AB: (N, 3) x (3, S) products,
    # no (N, S, 3) array (five times faster; the cancellation costs 1e-13 m at 3 m from the origin).
    along = P @ AB.T - (A * AB).sum(axis=1)
    u = np.clip(along / L2, 0.0, 1.0)
    d2 = (P * P).sum(axis=1)[:, None] - 2.0 * (P @ A.T) + (A * A).sum(axis=1) - 2.0 * u * along + u * u * L2
    return np.sqrt(np.maximum(d2, 0.0)) - radii, u


class _FrameFit:
    """The cost of one frame and its Jacobian in closed form (see the module docstring).

    ``previous`` (J, 3) adds the smoothness prior, ``tips`` ((k,) joint indices, (k, 3) targets)
    pulls those joints to targets set by NSS's leaves (:func:`tip_targets`; initialisation only)."""

    def __init__(self, model: BodyModel, points: np.ndarray, tree, voxel_size: float, params: VolumeTrackingParams,
                 previous: np.ndarray | None = None, tips: tuple | None = None):
        self.model, self.points, self.tree = model, points, tree
        self.half_voxel = 0.5 * voxel_size
        self.params = params
        self.bones = model.bones
        self.parent = model.parents[self.bones]
        self.r = model.radii[self.bones]
        self.pa, self.pb, self.L = model.pairs()
        self.u = np.linspace(0.0, 1.0, params.samples_per_bone)
        # The inside term's axis points: each bone's, at these parameters.
        self.sample_bone = np.repeat(np.arange(len(self.bones)), len(self.u))
        self.sample_u = np.tile(self.u, len(self.bones))
        self.J = len(model.joints)
        # Each data term counts as much as ``max_points`` voxels would, however many it has.
        self.wv = params.volume_weight * np.sqrt(params.max_points / len(points))
        self.wi = params.inside_weight * np.sqrt(params.max_points / (len(self.bones) * len(self.u)))
        self.previous = previous
        self.ws = params.smooth_weight if previous is not None else 0.0
        self.tips = tips
        self.wt = params.tip_weight if tips is not None else 0.0
        self.twist_joints = _trunk_lines(model)
        self.cos_limit = float(np.cos(np.radians(params.max_trunk_twist)))
        self._last = None

    def _parts(self, x: np.ndarray):
        # The optimiser asks for the Jacobian at the point whose residuals it just had.
        key = x.tobytes()
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        parts = self._compute_parts(x)
        self._last = (key, parts)
        return parts

    def _compute_parts(self, x: np.ndarray):
        X = x.reshape(self.J, 3)
        A, B = X[self.parent], X[self.bones]
        out, u = _surface_terms(self.points, A, B, self.r)
        k = out.argmin(axis=1)
        n = np.arange(len(self.points))
        vol = np.maximum(out[n, k], 0.0)
        # The unit vector from each point's nearest bone axis to it, for that bone only.
        diff = self.points - (A[k] + u[n, k][:, None] * (B - A)[k])
        unit = diff / np.maximum(np.linalg.norm(diff, axis=1), 1e-12)[:, None]
        S = (A[:, None, :] + self.u[None, :, None] * (B - A)[:, None, :]).reshape(-1, 3)
        dist, idx = self.tree.query(S)
        ins = np.maximum(dist - self.half_voxel, 0.0)
        grad = (S - self.tree.data[idx]) / np.maximum(dist, 1e-12)[:, None]
        D = X[self.pb] - X[self.pa]
        length = np.linalg.norm(D, axis=1)
        return (X, (vol, k, u[n, k], unit), (ins, grad), (length, D / np.maximum(length, 1e-12)[:, None]),
                self._twist(X))

    def residuals(self, x: np.ndarray) -> np.ndarray:
        X, (vol, *_), (ins, _), (length, _), (twist, _) = self._parts(x)
        parts = [self.wv * vol, self.wi * ins, self.params.length_weight * (length - self.L)]
        if self.previous is not None:
            parts.append(self.ws * (X - self.previous).ravel())
        if self.tips is not None:
            parts.append(self.wt * (X[self.tips[0]] - self.tips[1]).ravel())
        parts.append(twist)
        return np.concatenate(parts)

    def _twist(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The trunk-twist limit's residual (1,) and its Jacobian row (1, 3 J): nil while the
        hips' and shoulders' lines are within ``max_trunk_twist`` of each other, past it the
        cosine's shortfall, so that a pelvis drifting round under the shoulders is held back."""
        (lh, rh), (ls, rs) = self.twist_joints
        u, v = X[lh] - X[rh], X[ls] - X[rs]
        nu, nv = max(float(np.linalg.norm(u)), 1e-12), max(float(np.linalg.norm(v)), 1e-12)
        cos = float(u @ v) / (nu * nv)
        row = np.zeros((1, 3 * self.J))
        excess = self.cos_limit - cos
        if excess <= 0.0:
            return np.zeros(1), row
        du = -(v / nv - cos * u / nu) / nu
        dv = -(u / nu - cos * v / nv) / nv
        for joint, d in ((lh, du), (rh, -du), (ls, dv), (rs, -dv)):
            row[0, 3 * joint:3 * joint + 3] += self.params.twist_weight * d
        return np.array([self.params.twist_weight * excess]), row

    def _rows(self, x: np.ndarray) -> tuple:
        """The Jacobian's rows in closed form, sparse. Every data and length row moves two joints
        a and b along one direction v, as ``ca v`` and ``cb v`` (a point on a bone at axis
        parameter u: 1 - u and u; a length: -1 and 1); rows whose residual is nil (a voxel
        inside the model, an axis point inside the volume) are left out. The priors' rows are
        diagonal: each of ``columns`` with ``weight`` and residual ``f``.

        Returns (row (R,), a, b, ca, cb (R,), v (R, 3), f (R,)) and (rows, columns, weight, f) of
        the diagonal ones, rows indexing :meth:`residuals`."""
        X, (vol, k, u, unit), (ins, grad), (length, e), _ = self._parts(x)
        on_volume, inside = np.flatnonzero(vol > 0), np.flatnonzero(ins > 0)
        bone_of, uu, k = self.sample_bone[inside], self.sample_u[inside], k[on_volume]
        nv, ni, lw = len(vol), len(ins), self.params.length_weight
        pairs = np.arange(len(self.pa))
        row = np.concatenate([on_volume, nv + inside, nv + ni + pairs])
        a = np.concatenate([self.parent[k], self.parent[bone_of], self.pa])
        b = np.concatenate([self.bones[k], self.bones[bone_of], self.pb])
        ca = np.concatenate([1 - u[on_volume], 1 - uu, -np.ones(len(pairs))])
        cb = np.concatenate([u[on_volume], uu, np.ones(len(pairs))])
        v = np.concatenate([-self.wv * unit[on_volume], self.wi * grad[inside], lw * e])
        f = np.concatenate([self.wv * vol[on_volume], self.wi * ins[inside], lw * (length - self.L)])
        first = nv + ni + len(pairs)
        diagonal = [np.zeros(0, dtype=int), np.zeros(0, dtype=int), np.zeros(0), np.zeros(0)]
        if self.previous is not None:
            diagonal = [first + np.arange(3 * self.J), np.arange(3 * self.J), np.full(3 * self.J, self.ws),
                        self.ws * (X - self.previous).ravel()]
            first += 3 * self.J
        if self.tips is not None:
            columns = (3 * np.asarray(self.tips[0])[:, None] + np.arange(3)).ravel()
            tips = [first + np.arange(len(columns)), columns, np.full(len(columns), self.wt),
                    self.wt * (X[self.tips[0]] - self.tips[1]).ravel()]
            diagonal = [np.concatenate([d, t]) for d, t in zip(diagonal, tips, strict=True)]
        return (row, a, b, ca, cb, v, f), tuple(diagonal)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """The residuals' Jacobian (m, 3 J), dense: for a solver that wants it
        (benchmarks/tracking_solver.py runs MINPACK on it); the fits use :meth:`normal_equations`."""
        (row, a, b, ca, cb, v, _), (drows, columns, weight, _) = self._rows(x)
        jac = np.zeros((len(self.residuals(x)), 3 * self.J))
        for axis in range(3):
            # A bone's two ends are different joints: one entry per row and column.
            jac[row, 3 * a + axis] += ca * v[:, axis]
            jac[row, 3 * b + axis] += cb * v[:, axis]
        jac[drows, columns] = weight
        jac[-1:] = self._parts(x)[4][1]
        return jac

    def normal_equations(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``J^T J`` (3 J, 3 J) and ``J^T f`` (3 J,) at ``x`` for :func:`levenberg_marquardt`,
        summed from :meth:`_rows` into 3 x 3 blocks, the dense Jacobian never made."""
        (_, a, b, ca, cb, v, f), (_, columns, weight, fd) = self._rows(x)
        n = self.J
        outer = (v[:, :, None] * v[:, None, :]).reshape(-1, 9)
        cell = np.concatenate([a * n + a, b * n + b, a * n + b, b * n + a])
        products = np.concatenate([ca * ca, cb * cb, ca * cb, ca * cb])
        blocks = np.bincount((9 * cell[:, None] + np.arange(9)).ravel(),
                             (products[:, None] * np.tile(outer, (4, 1))).ravel(), minlength=9 * n * n)
        normal = blocks.reshape(n, n, 3, 3).transpose(0, 2, 1, 3).reshape(3 * n, 3 * n)
        ends = np.concatenate([a, b])
        gradient = np.bincount((3 * ends[:, None] + np.arange(3)).ravel(),
                               (np.concatenate([ca, cb])[:, None] * np.tile(v * f[:, None], (2, 1))).ravel(),
                               minlength=3 * n)
        np.add.at(normal, (columns, columns), weight**2)
        np.add.at(gradient, columns, weight * fd)
        twist, row = self._parts(x)[4]
        if twist[0] > 0.0:
            normal += row.T @ row
            gradient += row[0] * twist[0]
        return normal, gradient

    def residual(self, x: np.ndarray) -> float:
        """The frame's fit residual in metres (module docstring), without the priors."""
        _, (vol, *_), (ins, _), *_ = self._parts(x)
        return float(np.sqrt(np.mean(np.concatenate([vol, ins]) ** 2)))


def _fit(model: BodyModel, frame: tuple, voxel_size: float, start: np.ndarray, params: VolumeTrackingParams,
         previous: np.ndarray | None = None, tips: tuple | None = None) -> tuple[np.ndarray, float]:
    points, tree = frame
    problem = _FrameFit(model, points, tree, voxel_size, params, previous, tips)
    # Every coordinate scaled by 5 cm (scipy's x_scale=0.05, as the fits were run with MINPACK).
    result = levenberg_marquardt(problem.residuals, problem.normal_equations, start.ravel(), 1 / 0.05,
                                 params.max_evaluations)
    return result.x.reshape(start.shape), problem.residual(result.x)


def mirrored(model: BodyModel, pose: np.ndarray) -> np.ndarray:
    """The pose (J, 3) with every left and right joint exchanged."""
    order = [model.joints.index(_other_side(j)) for j in model.joints]
    return pose[order]


def _other_side(name: str) -> str:
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.startswith("right_"):
        return "left_" + name[6:]
    return name


def _match_tips(leaves: np.ndarray, tips: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """NSS's leaves (k, 3) matched one to one to the nearest of the tracked tips (5, 3,
    ``TIPS`` order; Hungarian, by distance): the matched tips' rows and their leaves (k, 3)."""
    from scipy.optimize import linear_sum_assignment

    leaves = np.asarray(leaves, dtype=np.float64)
    rows, cols = linear_sum_assignment(np.linalg.norm(np.asarray(tips)[:, None] - leaves[None], axis=-1))
    order = np.argsort(rows)
    return rows[order], leaves[cols[order]]


def identify_tips(leaves: np.ndarray, occupied: np.ndarray, height: float, up_axis: int = 1,
                  previous: np.ndarray | None = None) -> np.ndarray:
    """NSS's leaves (k, 3; 3 <= k <= 5) as the model's tips (5, 3, ``TIPS`` order: head, left
    hand, right hand, left foot, right foot; a tip no leaf shows is NaN).

    With ``previous`` tips (5, 3) the leaves are matched to them (Hungarian, by distance).
    Without: the two lowest leaves are the feet (with fewer than five, if both are near the
    floor); of the others the head is the one with the most volume about it (a head is a
    ball, a hand the end of a thin arm) of those in the volume's upper half (of all, where
    none is), and the rest are hands; left is ``up x forward``,
    forward the way the feet point (:func:`feet_forward`), else as the hands or the
    shoulders' line (:func:`shoulder_line`) say.
    """
    leaves = np.asarray(leaves, dtype=np.float64)
    tips = np.full((len(TIPS), 3), np.nan)
    if previous is not None:
        rows, matched = _match_tips(leaves, previous)
        tips[rows] = matched
        return tips
    if not 3 <= len(leaves) <= 5:
        raise CaptureError(f"{len(leaves)} leaves: the head and both feet need at least 3, the model has 5 tips")
    up = np.eye(3)[up_axis]
    occupied = np.asarray(occupied, dtype=np.float64)
    heights = leaves @ up
    feet = list(np.argsort(heights)[:2])
    upper = [i for i in range(len(leaves)) if i not in feet]
    if len(leaves) < 5:
        # With a limb unseen a low hand can be among the two lowest leaves: a foot is near
        # the floor. One leaf there is both feet standing together, and names neither.
        floor = heights - float((occupied @ up).min()) < 0.15 * height
        upper = [i for i in range(len(leaves)) if not floor[i]]
        feet = feet if floor[feet].all() else []
    # A leaf at the knees, by a thigh, can have more volume about it than the head: the head
    # is looked for in the upper half of the volume first (in every frame of the 181 takes
    # of benchmarks/README.md the head's tip is at least 0.56 of the body's span up).
    h = occupied @ up
    high = [i for i in upper if heights[i] - h.min() >= 0.5 * (h.max() - h.min())] or upper
    near = [int((np.linalg.norm(occupied - leaves[i], axis=1) < 0.06 * height).sum()) for i in high]
    head = high[int(np.argmax(near))]
    hands = [i for i in upper if i != head][:2]
    forward = feet_forward(leaves[feet], occupied, height, up_axis)
    if np.linalg.norm(forward) < 1e-9 and len(hands) == 2:
        forward = np.cross(leaves[hands[0]] - leaves[hands[1]], up)
    if np.linalg.norm(forward) < 1e-9:
        forward = np.cross(shoulder_line(occupied, height, up_axis), up)
    left = np.cross(up, forward)
    hands.sort(key=lambda i: -float((leaves[i] - leaves[head]) @ left))
    feet.sort(key=lambda i: -float(leaves[i] @ left))
    tips[0] = leaves[head]
    if feet:
        tips[3], tips[4] = leaves[feet[0]], leaves[feet[1]]
    if len(hands) == 2:
        tips[1], tips[2] = leaves[hands[0]], leaves[hands[1]]
    elif hands:
        # One hand seen: its side is the side of the head it is on.
        tips[1 if (leaves[hands[0]] - leaves[head]) @ left > 0 else 2] = leaves[hands[0]]
    return tips


def shoulder_line(occupied: np.ndarray, height: float, up_axis: int = 1) -> np.ndarray:
    """The horizontal axis (unit, (3,)) along which the volume's chest band is widest: the
    line of the shoulders, the arms hanging or not (the voxels from 0.68 to 0.8 of
    ``height`` above the lowest, the trunk's and upper arms' where the body stands; the
    whole volume's widest axis is the legs' where a foot steps forward). Its sign is arbitrary."""
    up = np.eye(3)[up_axis]
    occupied = np.asarray(occupied, dtype=np.float64)
    h = occupied @ up - float((occupied @ up).min())
    band = occupied[(h > 0.68 * height) & (h < 0.8 * height)]
    band = band if len(band) >= 10 else occupied
    flat = band - band.mean(axis=0)
    flat -= np.outer(flat @ up, up)
    return np.linalg.svd(flat, full_matrices=False)[2][0]


def feet_forward(feet: np.ndarray, occupied: np.ndarray, height: float, up_axis: int = 1) -> np.ndarray:
    """The horizontal way the feet point, from their leaves (2, 3): each foot's leaf ahead of
    its shank's voxels (``occupied`` (N, 3)). Not normalised; zeros where the feet do not say."""
    up = np.eye(3)[up_axis]
    forward = np.zeros(3)
    for leaf in np.asarray(feet, dtype=np.float64):
        h = (occupied - leaf) @ up
        shank = occupied[(h > 0.06 * height) & (h < 0.2 * height)
                         & (np.linalg.norm(occupied - leaf, axis=1) < 0.25 * height)]
        if len(shank):
            forward += leaf - shank.mean(axis=0)
    return forward - (forward @ up) * up


def _frame(occupied: np.ndarray, params: VolumeTrackingParams) -> tuple:
    from scipy.spatial import cKDTree

    occupied = np.asarray(occupied, dtype=np.float64)
    return _thin(occupied, params.max_points), cKDTree(occupied)


def _start_pose(model: BodyModel, frame: tuple, occupied: np.ndarray, tips: np.ndarray, height: float,
                voxel_size: float, params: VolumeTrackingParams, up_axis: int,
                start: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """A pose fitted from ``start`` (default: standing under the head, facing as the tips
    say) with the tips (5, 3) pulled to NSS's leaves (to a radius inside them,
    :func:`tip_targets`), then refined on the volume alone. A tip no leaf shows (a NaN row: a
    hand on the trunk) is not pulled, and without both hands the
    feet say where the body faces (:func:`feet_forward`). Without tips the standing pose
    stands under the volume's centre, its shoulders along the volume's widest horizontal
    axis, and only the volume fits it.

    Where both feet are seen, a standing start is fitted under both labellings of the feet,
    and, where both hands are seen too, also facing across the shoulders' line; a fit from
    ``start`` whose trunk is twisted past ``params.max_trunk_twist`` (:func:`trunk_twist`) is
    fitted again with the feet's tips exchanged. Of the fits within the limit the one of
    least residual is kept (of all, where none is). In a stride, the feet one ahead of the
    other and the hands swinging fore and aft, which foot is the left is a guess and the
    hands' line a poor guide to the body's left; a wrong guess turns the pelvis half round
    under the shoulders and fits the volume as well as the right one, or better. Fitting the
    standing start's four readings always, not only past the limit, also catches a guess
    that twists the trunk less than the limit (benchmarks/README.md)."""
    pose, res = _pulled_fit(model, frame, occupied, tips, height, voxel_size, params, up_axis, start)
    if tips is None or np.isnan(tips[3:5]).any():
        return pose, res
    if start is None:
        options = [(exchanged_feet(tips), False)]
        if not np.isnan(tips[1:3]).any():
            options += [(option, True) for option in (tips, exchanged_feet(tips))]
    elif trunk_twist(model, pose) > params.max_trunk_twist:
        options = [(exchanged_feet(tips), False)]
    else:
        return pose, res
    fits = [(pose, res)] + [_pulled_fit(model, frame, occupied, option, height, voxel_size, params, up_axis, start,
                                        face_shoulders) for option, face_shoulders in options]
    return min(fits, key=lambda f: (trunk_twist(model, f[0]) > params.max_trunk_twist, f[1]))


def trunk_twist(model: BodyModel, pose: np.ndarray) -> float:
    """The angle (degrees) between the line from the right hip joint to the left and the line
    from the right shoulder joint to the left, in ``pose`` (J, 3): 0 standing straight, 180
    with the pelvis turned half round (at most 54 in 181 motion-capture takes,
    benchmarks/README.md)."""
    (lh, rh), (ls, rs) = _trunk_lines(model)
    hips, shoulders = pose[lh] - pose[rh], pose[ls] - pose[rs]
    cos = hips @ shoulders / max(float(np.linalg.norm(hips) * np.linalg.norm(shoulders)), 1e-12)
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def _trunk_lines(model: BodyModel) -> tuple[tuple[int, int], tuple[int, int]]:
    """The joint indices of the trunk's two lines: (left hip, right hip), (left shoulder, right shoulder)."""
    J = model.joints
    return (J.index("left_hip"), J.index("right_hip")), (J.index("left_shoulder"), J.index("right_shoulder"))


def _pulled_fit(model: BodyModel, frame: tuple, occupied: np.ndarray, tips: np.ndarray, height: float,
                voxel_size: float, params: VolumeTrackingParams, up_axis: int,
                start: np.ndarray | None = None, face_shoulders: bool = False) -> tuple[np.ndarray, float]:
    """:func:`_start_pose`'s fit, for one labelling of the tips; with ``face_shoulders`` the
    standing start faces across the shoulders' line even where both hands are seen (their
    line is no guide to the body's left where the arms swing fore and aft)."""
    up = np.eye(3)[up_axis]
    tip_index = np.array([model.joints.index(t) for t in TIPS])
    seen = None if tips is None else ~np.isnan(tips).any(axis=1)
    if start is None:
        low = float((occupied @ up).min())
        if tips is None:
            centre, left = occupied.mean(axis=0), shoulder_line(occupied, height, up_axis)
        elif seen[1] and seen[2] and not face_shoulders:
            centre, left = tips[0], tips[1] - tips[2]
        else:
            # The shoulders' line, facing the way the feet point where they say, the hands'
            # side where both are seen.
            centre, left = tips[0], shoulder_line(occupied, height, up_axis)
            if seen[3] and seen[4] and np.cross(left, up) @ feet_forward(tips[3:5], occupied, height, up_axis) < 0:
                left = -left
            if seen[1] and seen[2] and left @ (tips[1] - tips[2]) < 0:
                left = -left
        start = standing_pose(height, centre - (centre @ up - low) * up, left, up_axis)
    if tips is not None:
        pulled = tip_targets(model, start, tip_index[seen], tips[seen])
        start, _ = _fit(model, frame, voxel_size, start, params, tips=(tip_index[seen], pulled))
    return _fit(model, frame, voxel_size, start, params, previous=start)


def turn_elbows(model: BodyModel, frame: tuple, pose: np.ndarray, voxel_size: float,
                params: VolumeTrackingParams) -> tuple[np.ndarray, float]:
    """The pose (J, 3) with each arm's elbow turned about its shoulder-wrist line by each of
    ``params.elbow_turns`` (degrees) and the frame fitted again, each arm's best kept where
    the fit's residual falls: a folded arm's elbow can settle on the wrong side of that line,
    a local minimum the fit does not leave by itself. Returns the pose and its residual."""
    from scipy.spatial.transform import Rotation

    pose, best = _fit(model, frame, voxel_size, pose, params, previous=pose)
    J = model.joints
    for side in ("left", "right"):
        s, e, w = (J.index(f"{side}_{k}") for k in ("shoulder", "elbow", "wrist"))
        axis = pose[w] - pose[s]
        norm = float(np.linalg.norm(axis))
        if norm < 1e-6:
            continue
        axis /= norm
        base = pose
        for degrees in params.elbow_turns:
            turned = base.copy()
            turned[e] = base[s] + Rotation.from_rotvec(np.radians(degrees) * axis).apply(base[e] - base[s])
            fitted, res = _fit(model, frame, voxel_size, turned, params, previous=turned)
            if res < best:
                pose, best = fitted, res
    return pose, best


def _search_order(n: int, first: int) -> list[int]:
    """Frames 0..n-1, ``first`` of them spread evenly over the take, then the rest coarse to fine."""
    order: list[int] = []
    k = max(1, first)
    while len(order) < n:
        order += [t for t in np.unique(np.linspace(0, n - 1, min(n, k)).round().astype(int)).tolist() if t not in order]
        k *= 2
    return order


def proportional_model(height: float, up_axis: int = 1, arm_scale: float = 1.0, shoulder_scale: float = 1.0,
                       trunk_scale: float = 1.0) -> BodyModel:
    """The model of an adult of ``height`` metres: bones and braces from ``STANDING``, capsule
    radii from ``CAPSULE_RADII``; the arms' bones ``arm_scale`` times as long, the shoulder
    joints ``shoulder_scale`` times as far apart and the spine from the pelvis to the chest
    ``trunk_scale`` times as long (all above it lowered with it, the legs kept)."""
    parents = np.array([-1 if p is None else MODEL_JOINTS.index(p) for p in MODEL_PARENTS.values()])
    braces = np.array([[MODEL_JOINTS.index(a), MODEL_JOINTS.index(b)] for a, b in BRACES])
    left = np.eye(3)[(up_axis + 1) % 3]
    rest = standing_pose(height, np.zeros(3), left, up_axis)
    arm = [j for j, name in enumerate(MODEL_JOINTS) if name.split("_", 1)[-1] in ("shoulder", *ARM_BONES)]
    # The arms hang from the shoulders, so moving them sideways together keeps their bones.
    rest[arm] += np.outer((shoulder_scale - 1.0) * (rest[arm] @ left), left)
    up = np.eye(3)[up_axis]
    upper = [j for j, name in enumerate(MODEL_JOINTS)
             if name in ("chest", "neck", "head", "head_end") or name.split("_", 1)[-1] in ("shoulder", *ARM_BONES)]
    spine = rest[MODEL_JOINTS.index("chest")] - rest[MODEL_JOINTS.index("pelvis")]
    rest[upper] -= (1.0 - trunk_scale) * (spine @ up) * up
    lengths = np.zeros(len(MODEL_JOINTS))
    bones = np.flatnonzero(parents >= 0)
    lengths[bones] = np.linalg.norm(rest[bones] - rest[parents[bones]], axis=1)
    lengths[[j for j in bones if MODEL_JOINTS[j].split("_", 1)[-1] in ARM_BONES]] *= arm_scale
    radii = np.array([0.0 if p < 0 else CAPSULE_RADII[j.removeprefix("left_").removeprefix("right_")] * height
                      for j, p in zip(MODEL_JOINTS, parents, strict=True)])
    return BodyModel(MODEL_JOINTS, parents, lengths, radii, height, braces,
                     np.linalg.norm(rest[braces[:, 1]] - rest[braces[:, 0]], axis=1))


def outside_share(model: BodyModel, pose: np.ndarray, tree, voxel_size: float, samples_per_bone: int = 40) -> float:
    """The share of the posed model's inside that lies outside the volume.

    ``samples_per_bone`` points spread uniformly through each capsule (a fixed seeded draw, so
    the measure is deterministic) count as outside where no occupied voxel centre is within
    half a voxel's diagonal. ``tree`` is a cKDTree of the occupied voxel centres. Unlike the
    fit's residual, which asks only the bones' axes to lie in the volume, this sees a capsule
    that bulges out of it: a limb too long folds, too wide sticks out.
    """
    rng = np.random.default_rng(0)
    bones = model.bones
    A, B, r = pose[model.parents[bones]], pose[bones], model.radii[bones]
    shape = (len(bones), samples_per_bone)
    u = rng.random(shape)[..., None]
    direction = rng.normal(size=(*shape, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    radius = r[:, None, None] * np.cbrt(rng.random(shape))[..., None]
    points = (A[:, None] + u * (B - A)[:, None] + direction * radius).reshape(-1, 3)
    dist, _ = tree.query(points)
    return float(np.mean(dist > 0.5 * np.sqrt(3) * voxel_size))


def uncovered_share(model: BodyModel, pose: np.ndarray, points: np.ndarray, voxel_size: float) -> float:
    """The share of the volume's ``points`` (N, 3) that the posed model does not cover: farther
    than half a voxel's diagonal outside every capsule. The counterpart of
    :func:`outside_share`: a limb or trunk too short leaves voxels bare."""
    bones = model.bones
    out, _ = _surface_terms(np.asarray(points, dtype=np.float64), pose[model.parents[bones]], pose[bones],
                            model.radii[bones])
    return float(np.mean(out.min(axis=1) > 0.5 * np.sqrt(3) * voxel_size))


def choose_sizes(height: float, frames: Sequence[tuple[np.ndarray, np.ndarray]], voxel_size: float,
                 params: VolumeTrackingParams, up_axis: int = 1) -> tuple[dict, dict]:
    """The arms' length, the shoulders' width and the trunk's length (scales of the
    proportions') that fit the frames best.

    Each candidate model is fitted to each frame (occupied voxels (N, 3), NSS's tips (5, 3))
    from the standing start with its tips pulled to the leaves, and scored by the mean over
    the frames of the model's inside that lies outside the volume (:func:`outside_share`)
    and, for the trunk, plus the volume the model leaves bare (:func:`uncovered_share`): the
    fit's residual hardly tells a wrong length from a right one (a long arm folds inside the
    volume as well as a right one lies in it). A coordinate search: the width first, at
    ``size_start_arm`` and the proportions' trunk, then the arms at that width, then the
    trunk at both; then again from the last choice, each size among its last value and the
    grid's values either side, for at most ``size_rounds`` rounds or until a round changes
    nothing. The width read at wrong arms or a wrong trunk is the search's weakness, and a
    later round reads it again at better ones.

    Returns the chosen scales (``{"arm", "shoulder", "trunk"}``) and, by (arm, shoulder,
    trunk) scale, every candidate's mean outside and uncovered shares.
    """
    quick = dataclasses.replace(params, max_points=params.size_points, max_evaluations=params.size_evaluations)
    arrays = [(np.asarray(occ, dtype=np.float64), tips) for occ, tips in frames]
    prepared = [(_frame(occ, quick), occ, tips) for occ, tips in arrays]
    shares: dict = {}

    def share(arm: float, shoulders: float, trunk: float, bare: bool) -> float:
        key = (arm, shoulders, trunk)
        if key not in shares:
            model = proportional_model(height, up_axis, arm, shoulders, trunk)
            both = []
            for frame, occupied, tips in prepared:
                # One reading of the tips, without :func:`_start_pose`'s others: refitting
                # only the twisted starts here cost 1.6 times the tracking's time on 24
                # takes for 0.9 mm (benchmarks/README.md, session 24).
                pose, _ = _pulled_fit(model, frame, occupied, tips, height, voxel_size, quick, up_axis)
                # frame: the thinned voxels and a tree of them all (_frame).
                both.append((outside_share(model, pose, frame[1], voxel_size),
                             uncovered_share(model, pose, frame[0], voxel_size)))
            shares[key] = tuple(np.mean(both, axis=0).tolist())
        outside, uncovered = shares[key]
        return outside + uncovered if bare else outside

    # An arm too long folds and sticks out; one too short leaves a hand's few voxels bare,
    # fewer than a long arm laid across the trunk covers (judged by both, the dance's arms
    # read 1.2 times too long), so the arms and the width are judged by what sticks out. A
    # trunk too short sticks nothing out and leaves the crown bare: it is judged by both.
    def tried(grid: tuple, value: float, first: bool) -> list:
        # The whole grid (and the start) in the first round; then the last choice and the
        # grid's values either side of it.
        grid = sorted({*grid, value})
        i = grid.index(value)
        return grid if first else grid[max(i - 1, 0):i + 2]

    arm, shoulders, trunk = params.size_start_arm, 1.0, 1.0
    for round_ in range(params.size_rounds):
        chosen, first = (arm, shoulders, trunk), round_ == 0
        shoulders = min(tried(params.shoulder_scales, shoulders, first), key=lambda w: share(arm, w, trunk, False))
        arm = min(tried(params.arm_scales, arm, first), key=lambda a: share(a, shoulders, trunk, False))
        trunk = min(tried(params.trunk_scales, trunk, first), key=lambda t: share(arm, shoulders, t, True))
        if (arm, shoulders, trunk) == chosen:
            break
    return {"arm": float(arm), "shoulder": float(shoulders), "trunk": float(trunk)}, shares


def acquire_model(volumes: Sequence[np.ndarray], curve_of, voxel_size: float, params: VolumeTrackingParams | None = None,
                  up_axis: int = 1, model: BodyModel | None = None) -> tuple[BodyModel, int, np.ndarray, np.ndarray]:
    """The model of a take, from ``params.model_frames`` frames in which NSS finds five leaves
    (looked for spread over the take, then in between, in at most ``search_frames``).

    The body's height is the median over those frames of the floor-to-crown height (the
    crown: the highest voxel about the head's leaf); bones, braces and capsule radii are
    ``STANDING`` and ``CAPSULE_RADII`` at that height, but for the arms' length, the
    shoulders' width and the trunk's length, which :func:`choose_sizes` picks on the first
    ``size_frames`` of those frames (bodies, and skeletons' conventions, differ most there). (Measuring each bone and
    radius from the volumes was tried and measured worse, benchmarks/README.md: where a
    forearm lies on the trunk its voxels and the trunk's cannot be told apart, so a radius
    grows, and a limb whose length is free folds inside the volume as readily as it
    shortens.) The first of those frames, in time, starts the tracking: the model fitted with
    its tips pulled to the leaves.

    A ``model`` given (a subject whose skeleton is known, for example from a marker session)
    is used as it is, its sizes unmeasured. ``curve_of(t)`` is frame t's NSS skeleton curve.
    Where no frame looked at shows five leaves, the frames with three or four (the head and
    feet, a hand perhaps) take their place, the most leaves first.

    Returns the model, that frame, its fitted pose (J, 3) and its tips (5, 3; a NaN row for
    a tip no leaf showed; None where no frame showed even the head and feet).
    """
    params = params or VolumeTrackingParams()
    up = np.eye(3)[up_axis]
    n = len(volumes)
    found, partial = [], []
    for t in _search_order(n, params.model_frames)[:params.search_frames]:
        curve = curve_of(t)
        if len(curve.leaves) == 5:
            found.append((t, curve.points[curve.leaves]))
            if len(found) == params.model_frames:
                break
        elif 3 <= len(curve.leaves) < 5:  # more than five: a leaf NSS split off, no tip to read
            partial.append((t, curve.points[curve.leaves]))
    if not found and partial:
        # No frame looked at shows five limbs (the arms on the trunk all along, as in a take
        # that starts at rest): the frames that show the head and feet, the most limbs first.
        found = sorted(partial, key=lambda f: -len(f[1]))[:params.model_frames]
    if not found:
        # Not even the head and feet: start from the most upright, standing, with no tips.
        spans = [float(np.ptp(np.asarray(v) @ up)) for v in volumes]
        found = [(int(np.argmax(spans)), None)]
    searched = list(found)
    found.sort(key=lambda f: f[0])
    heights = []
    for t, leaves in found:
        occupied = np.asarray(volumes[t], dtype=np.float64)
        h = occupied @ up
        span = float(h.max() - h.min())
        if leaves is None:
            heights.append(span)
            continue
        tips = identify_tips(leaves, occupied, span, up_axis)
        top = occupied[np.linalg.norm(occupied - tips[0], axis=1) < 0.1 * span] @ up
        heights.append(float(top.max() - h.min()) if len(top) else span)
    if model is None:
        height = float(np.median(heights))
        sized = [(volumes[t], identify_tips(leaves, np.asarray(volumes[t], dtype=np.float64), height, up_axis))
                 for t, leaves in searched[:params.size_frames] if leaves is not None]
        scales = choose_sizes(height, sized, voxel_size, params, up_axis)[0] if sized else {}
        model = proportional_model(height, up_axis, scales.get("arm", 1.0), scales.get("shoulder", 1.0),
                                   scales.get("trunk", 1.0))
    height = model.height
    t0, leaves = found[0]
    occupied = np.asarray(volumes[t0], dtype=np.float64)
    tips0 = None if leaves is None else identify_tips(leaves, occupied, height, up_axis)
    frame = _frame(occupied, params)
    pose0, _ = _start_pose(model, frame, occupied, tips0, height, voxel_size, params, up_axis)
    if params.elbow_turns:
        pose0, _ = turn_elbows(model, frame, pose0, voxel_size, params)
    return model, t0, pose0, tips0


def track_volumes(volumes: Sequence[np.ndarray], voxel_size: float, curve_of, params: VolumeTrackingParams | None = None,
                  up_axis: int = 1, progress=None, model: BodyModel | None = None) -> VolumeTrack:
    """Track a take: :func:`acquire_model`, then every frame fitted from its neighbour's pose,
    forwards from the model's first frame and backwards before it.

    Parameters
    ----------
    volumes : sequence of ndarray (N_t, 3)
        Each frame's occupied voxel centres, metres.
    voxel_size : float
        Metres.
    curve_of : callable
        ``curve_of(t)``: frame t's NSS skeleton curve, asked for only where it is needed
        (the model's frames and frames whose fit is poor).
    up_axis : int
        The world's up axis (0, 1, 2 for x, y, z).
    progress : callable, optional
        ``progress(done, total)`` after each frame.
    model : BodyModel, optional
        The subject's model, if known; by default :func:`acquire_model` builds one.
    """
    params = params or VolumeTrackingParams()
    n = len(volumes)
    for t, v in enumerate(volumes):
        if len(v) < 10:
            raise CaptureError(f"frame {t}: the volume has {len(v)} occupied voxels, too few to track")
    asked: dict = {}
    nss = curve_of

    def curve_once(t: int):
        if t not in asked:  # NSS is the costly part: each frame at most once
            asked[t] = nss(t)
        return asked[t]

    model, t0, pose0, _ = acquire_model(volumes, curve_once, voxel_size, params, up_axis, model)
    positions = np.zeros((n, len(model.joints), 3))
    residual = np.zeros(n)
    initialised = np.zeros(n, dtype=bool)
    positions[t0], initialised[t0] = pose0, True
    # What this take's volumes let a fit reach: the first pose's residual, fitted from five leaves.
    reference = _FrameFit(model, *_frame(np.asarray(volumes[t0], dtype=np.float64), params), voxel_size,
                          params).residual(pose0.ravel())
    centres = horizontal_centres(volumes, up_axis) if params.follow_volume else np.zeros((n, 3))
    done = 0
    for step, order in ((1, range(t0, n)), (-1, range(t0 - 1, -1, -1))):
        previous = pose0
        for t in order:
            occupied = np.asarray(volumes[t], dtype=np.float64)
            frame = _frame(occupied, params)
            if t != t0:
                previous = previous + (centres[t] - centres[t - step])
            pose, res = _fit(model, frame, voxel_size, previous, params, previous=previous)
            if t != t0 and res > params.restart_ratio * reference:
                pose, res = _retry_poor(model, frame, voxel_size, params, positions, centres, t, step, t0,
                                        previous, pose, res)
                curve = curve_once(t)
                if len(curve.leaves) == 5:
                    again, res_again = restart_from_leaves(model, frame, occupied, curve.points[curve.leaves],
                                                           previous, voxel_size, params, up_axis)
                    if res_again < res:
                        pose, res, initialised[t] = again, res_again, True
            if params.max_hand_bend < 180.0:
                pose, res = straighten_hands(model, frame, voxel_size, params, pose, res)
            positions[t], residual[t] = pose, res
            if initialised[t] and t != t0:
                _repair_behind(model, volumes, voxel_size, params, positions, residual, initialised, t, -step,
                               centres)
            previous = pose
            done += 1
            if progress is not None:
                progress(done, n)
    _refit_poor(model, volumes, voxel_size, params, positions, residual, initialised, curve_once)
    return VolumeTrack(positions, residual, initialised, model)


def _retry_poor(model: BodyModel, frame: tuple, voxel_size: float, params: VolumeTrackingParams,
                positions: np.ndarray, centres: np.ndarray, t: int, step: int, t0: int, previous: np.ndarray,
                pose: np.ndarray, res: float) -> tuple[np.ndarray, float]:
    """Frame ``t``, poorly fitted as (``pose``, ``res``) from ``previous``, fitted again from
    the starts ``params.retry_moving`` and ``params.retry_legs_exchanged`` ask for; the best
    of all and its residual. The velocity is the tracked one between the two frames behind
    ``t`` (the way the pass runs, ``step``), less the volume's shift already in ``previous``."""
    starts = []
    behind, before = t - step, t - 2 * step
    # Forwards, the frames before t0 are not tracked yet; backwards, every frame after t is.
    if params.retry_moving and 0 <= before < len(positions) and (before >= t0 or step < 0):
        starts.append(previous + positions[behind] - positions[before] - (centres[behind] - centres[before]))
    if params.retry_legs_exchanged:
        starts.append(exchanged_legs(model, previous))
    for start in starts:
        again, res_again = _fit(model, frame, voxel_size, start, params, previous=start)
        if res_again < res:
            pose, res = again, res_again
    return pose, res


def hand_bend(model: BodyModel, pose: np.ndarray, side: str) -> float:
    """The angle (degrees) between the ``side`` ("left" or "right") forearm, elbow to wrist,
    and its hand, wrist to the hand's end, in ``pose`` (J, 3): 0 with the hand straight on
    the forearm, 180 folded back along it (at most 70 in 180 of the 181 takes of
    ../shared/data, benchmarks/README.md)."""
    e, w, h = (model.joints.index(f"{side}_{k}") for k in ("elbow", "wrist", "wrist_end"))
    forearm, hand = pose[w] - pose[e], pose[h] - pose[w]
    cos = forearm @ hand / max(float(np.linalg.norm(forearm) * np.linalg.norm(hand)), 1e-12)
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def straighten_hands(model: BodyModel, frame: tuple, voxel_size: float, params: VolumeTrackingParams,
                     pose: np.ndarray, res: float) -> tuple[np.ndarray, float]:
    """``pose`` (J, 3), fitted to ``frame`` at residual ``res``, with each hand bent past
    ``params.max_hand_bend`` on its forearm (:func:`hand_bend`) fitted again from the hand
    laid straight along the forearm, kept where the residual falls; the pose and its residual.

    A hand folded back lies on its forearm's voxels, which it fits about as well as its own:
    a local minimum no wrist can reach, that the fit does not leave by itself."""
    J = model.joints.index
    for side in ("left", "right"):
        if hand_bend(model, pose, side) <= params.max_hand_bend:
            continue
        e, w, h = J(f"{side}_elbow"), J(f"{side}_wrist"), J(f"{side}_wrist_end")
        forearm = pose[w] - pose[e]
        start = pose.copy()
        start[h] = pose[w] + model.lengths[h] * forearm / max(float(np.linalg.norm(forearm)), 1e-12)
        again, res_again = _fit(model, frame, voxel_size, start, params, previous=start)
        if res_again < res:
            pose, res = again, res_again
    return pose, res


def exchanged_legs(model: BodyModel, pose: np.ndarray) -> np.ndarray:
    """The pose (J, 3) with the two legs' knees, ankles and feet exchanged, the hips kept."""
    out = np.array(pose, dtype=np.float64)
    for joint in ("knee", "ankle", "ankle_end"):
        left, right = model.joints.index(f"left_{joint}"), model.joints.index(f"right_{joint}")
        out[[left, right]] = out[[right, left]]
    return out


def restart_from_leaves(model: BodyModel, frame: tuple, occupied: np.ndarray, leaves: np.ndarray,
                        previous: np.ndarray, voxel_size: float, params: VolumeTrackingParams,
                        up_axis: int = 1) -> tuple[np.ndarray, float]:
    """A frame fitted again from NSS's five leaves (5, 3), starting from ``previous`` (J, 3):
    the leaves matched to the previous pose's tips (:func:`identify_tips`), and again with the
    two feet's exchanged; the exchanged fit where its residual is below ``exchange_margin``
    times the matched one's, else the matched fit; and its residual.

    A leg the previous pose left behind, lying on the other, is nearer the other foot's leaf
    than its own, and the match by distance then gives each leg the other's foot: both
    readings are fitted and the volume says which is right."""
    tip_index = np.array([model.joints.index(t) for t in TIPS])
    tips = identify_tips(leaves, occupied, model.height, up_axis, previous[tip_index])
    matched, exchanged = (_start_pose(model, frame, occupied, option, model.height, voxel_size, params, up_axis,
                                      start=previous) for option in (tips, exchanged_feet(tips)))
    return exchanged if exchanged[1] < params.exchange_margin * matched[1] else matched


def exchanged_feet(tips: np.ndarray) -> np.ndarray:
    """Tips (5, 3, ``TIPS`` order) with the left and right foot's exchanged."""
    feet = [TIPS.index("left_ankle_end"), TIPS.index("right_ankle_end")]
    out = np.array(tips, dtype=np.float64)
    out[feet] = out[feet[::-1]]
    return out


def horizontal_centres(volumes: Sequence[np.ndarray], up_axis: int = 1) -> np.ndarray:
    """Each frame's centroid of its occupied voxels (T, 3), metres, with its up coordinate 0."""
    up = np.eye(3)[up_axis]
    centres = np.array([np.asarray(v, dtype=np.float64).mean(axis=0) for v in volumes])
    return centres - np.outer(centres @ up, up)


def _refit_poor(model: BodyModel, volumes: Sequence[np.ndarray], voxel_size: float, params: VolumeTrackingParams,
                positions: np.ndarray, residual: np.ndarray, initialised: np.ndarray, curve_of) -> None:
    """Fit each frame still poorly fitted (no five-limb restart reached it, forwards or back)
    once more from where it is, with the tips NSS's curve does show (at least
    ``params.partial_leaves`` of them) pulled to its leaves, each leaf to the nearest tip;
    kept where the residual falls (in place, the frame marked initialised). Only after the
    passes: restarting from fewer limbs within a pass can set the tracking on a wrong branch
    that the next five-limb restart would have avoided (benchmarks/README.md)."""
    tip_index = np.array([model.joints.index(t) for t in TIPS])
    for t in np.flatnonzero(residual > params.reinit_residual * voxel_size).tolist():
        curve = curve_of(t)
        if not params.partial_leaves <= len(curve.leaves) < 5:
            continue
        rows, leaves = _match_tips(curve.points[curve.leaves], positions[t][tip_index])
        frame = _frame(np.asarray(volumes[t], dtype=np.float64), params)
        targets = tip_targets(model, positions[t], tip_index[rows], leaves)
        pulled, _ = _fit(model, frame, voxel_size, positions[t], params, tips=(tip_index[rows], targets))
        again, res_again = _fit(model, frame, voxel_size, pulled, params, previous=pulled)
        if res_again < residual[t]:
            positions[t], residual[t], initialised[t] = again, res_again, True


def _repair_behind(model: BodyModel, volumes: Sequence[np.ndarray], voxel_size: float, params: VolumeTrackingParams,
                   positions: np.ndarray, residual: np.ndarray, initialised: np.ndarray, t: int, step: int,
                   centres: np.ndarray) -> None:
    """Track back from a re-initialised frame ``t`` over the poor frames the tracking drifted
    through before reaching it (``step`` -1 when the tracking ran forwards), keeping each
    refit that is better, until a frame is an initialised one or is not improved. Nothing is
    done unless the frame just behind ``t`` fits poorly."""
    s = t + step
    if not (0 <= s < len(volumes)) or residual[s] <= params.reinit_residual * voxel_size:
        return
    while 0 <= s < len(volumes) and not initialised[s]:
        previous = positions[s - step] + (centres[s] - centres[s - step])
        pose, res = _fit(model, _frame(np.asarray(volumes[s], dtype=np.float64), params), voxel_size, previous, params,
                         previous=previous)
        if res >= residual[s]:
            return
        positions[s], residual[s] = pose, res
        s += step


def motion_from_track(tracked: VolumeTrack, frame_rate: float) -> Motion:
    """The tracked poses as a :class:`~ingest.Motion` over the model's joints (canonical names)
    (:func:`motion_from_joint_positions` with the model's bone lengths)."""
    model = tracked.model
    return motion_from_joint_positions(model.joints, model.parents, tracked.positions, frame_rate, model.lengths)


def motion_from_joint_positions(joints: Sequence[str], parents: np.ndarray, positions: np.ndarray,
                                frame_rate: float, lengths: np.ndarray | None = None) -> Motion:
    """Joint positions over a tree as a :class:`~ingest.Motion` (canonical names kept).

    Each joint's frame turns Z along its bone to its first child; a joint with several
    children (the pelvis, the neck) reaches the others through zero-length joints of their
    own (``pelvis_to_left_hip``), so that every offset is a constant bone length. A joint
    named ``*_end`` with no children becomes its parent's End Site.

    Parameters
    ----------
    joints : sequence of str, length J
    parents : ndarray (J,) int
        Parent joint index, -1 for the root.
    positions : ndarray (F, J, 3)
        Metres; the root's is the motion's translation.
    frame_rate : float
    lengths : ndarray (J,), optional
        Bone length ending at each joint, metres; default: its median over the frames.
    """
    from scipy.spatial.transform import Rotation

    from pdbv.ingest.motion import EndSite

    from .model import _link_frames

    P = np.asarray(positions, dtype=np.float64)
    tree, joints = np.asarray(parents), tuple(joints)
    if lengths is None:
        bone = np.linalg.norm(P - P[:, np.maximum(tree, 0)], axis=-1)
        lengths = np.where(tree < 0, 0.0, np.median(bone, axis=0))
    lengths = np.asarray(lengths, dtype=np.float64)
    n_frames = len(P)
    children = {j: [int(c) for c in np.flatnonzero(tree == j)] for j in range(len(joints))}
    names, parents, offsets, world, index = [], [], [], [], {}
    end_sites = []
    up = np.broadcast_to(np.eye(3), (n_frames, 3, 3))

    def add(name: str, parent: int, offset: np.ndarray, frame: np.ndarray) -> int:
        names.append(name)
        parents.append(parent)
        offsets.append(offset)
        world.append(frame)
        return len(names) - 1

    def frame_towards(j: int, child: int, parent_frame: np.ndarray) -> np.ndarray:
        return _link_frames(P[:, child] - P[:, j], parent_frame)

    def visit(j: int, parent: int, offset: np.ndarray) -> None:
        kids = [c for c in children[j] if not joints[c].endswith("_end")]
        tips = [c for c in children[j] if joints[c].endswith("_end")]
        parent_frame = up if parent < 0 else world[parent]
        first = (kids or tips)[0] if (kids or tips) else None
        frame = parent_frame if first is None else frame_towards(j, first, parent_frame)
        me = add(joints[j], parent, offset, frame)
        index[j] = me
        for c in tips:
            end_sites.append(EndSite(me, np.array([0.0, 0.0, lengths[c]])))
        for c in kids:
            if c == first:
                visit(c, me, np.array([0.0, 0.0, lengths[c]]))
            else:
                via = add(f"{joints[j]}_to_{joints[c]}", me, np.zeros(3), frame_towards(j, c, frame))
                visit(c, via, np.array([0.0, 0.0, lengths[c]]))

    visit(int(np.flatnonzero(tree < 0)[0]), -1, np.zeros(3))
    rotations = np.zeros((n_frames, len(names), 4))
    for j in range(len(names)):
        local = world[j] if parents[j] < 0 else np.einsum("fji,fjk->fik", world[parents[j]], world[j])
        rotations[:, j] = Rotation.from_matrix(local).as_quat()
    translations = np.broadcast_to(np.asarray(offsets), (n_frames, len(names), 3)).copy()
    translations[:, 0] = P[:, 0]
    channels = [("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")] + \
               [("Zrotation", "Xrotation", "Yrotation")] * (len(names) - 1)
    skeleton = Skeleton(tuple(names), np.array(parents), np.array(offsets), tuple(channels), tuple(end_sites))
    return Motion(skeleton, continuous_quaternions(rotations), translations, frame_rate,
                  {"units": "m", "source": "capture (tracked)", "skeleton_family": None, "canonical_names": True})
