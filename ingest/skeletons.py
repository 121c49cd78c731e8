"""Known source skeletons: their length units, canonical joint names and DOF presets.

Canonical names are one vocabulary for the joints that matter across sources, so that
``LeftArm`` (Mixamo-like), ``UpperArm_L`` (Bandai Namco), ``LeftShoulder`` (CMU) and
``left_shoulder`` (DeepMimic) all become ``left_shoulder``: the joint that rotates the
upper arm. The set: ``pelvis spine chest chest2 neck head`` and, per side,
``{left,right}_{collar,shoulder,elbow,wrist,hip,knee,ankle,toe}``. Joints with no
canonical name (fingers, twist bones, dummy roots) keep their source names.

Units per known source (``--units auto``): Bandai Namco: cm; CMU 31-joint: the CMU unit
(1/0.45 inch = 0.05644 m, per the CMU FAQ); IClone CMU character: cm; DeepMimic: m.
An unknown skeleton is assumed to be in cm, and the assumption is recorded.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import MotionError

UNIT_SCALE = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    "cmu": 0.0254 / 0.45,
}
DEFAULT_UNITS = "cm"

CANONICAL_JOINTS = (
    "pelvis", "spine", "chest", "chest2", "neck", "head",
    *(f"{s}_{j}" for s in ("left", "right")
      for j in ("collar", "shoulder", "elbow", "wrist", "hip", "knee", "ankle", "toe")),
)

# Joints that make up the seed-style body (no fingers, toes, twist bones or dummy roots).
BODY_JOINTS = tuple(j for j in CANONICAL_JOINTS if not j.endswith("_toe"))
UPPER_BODY_JOINTS = ("pelvis", "spine", "chest", "chest2", "neck", "head",
                     *(f"{s}_{j}" for s in ("left", "right") for j in ("collar", "shoulder", "elbow", "wrist")))
END_EFFECTORS = ("left_wrist", "right_wrist", "left_ankle", "right_ankle", "head")


def _sided(table: dict[str, str], left: str, right: str) -> dict[str, str]:
    """Expand ``{'Shoulder{S}': 'collar'}`` into both sides."""
    out = {}
    for pattern, canon in table.items():
        out[pattern.format(S=left)] = f"left_{canon}"
        out[pattern.format(S=right)] = f"right_{canon}"
    return out


@dataclass(frozen=True)
class SkeletonFamily:
    """A known source skeleton.

    Attributes
    ----------
    name : str
    units : str
        Length unit of its files (a key of :data:`UNIT_SCALE`).
    canonical : dict
        Source joint name -> canonical joint name.
    signature : frozenset
        Joint names whose presence identifies the family.
    """

    name: str
    units: str
    canonical: dict
    signature: frozenset

    def matches(self, joint_names) -> bool:
        return self.signature <= set(joint_names)


CMU_31 = SkeletonFamily(
    name="cmu-31",
    units="cmu",
    canonical={
        "Hips": "pelvis", "lowerback": "spine", "Chest": "chest", "Chest2": "chest2",
        "lowerneck": "neck", "Head": "head",
        **_sided({"{S}Collar": "collar", "{S}Shoulder": "shoulder", "{S}Elbow": "elbow",
                  "{S}Wrist": "wrist", "{S}Hip": "hip", "{S}Knee": "knee", "{S}Ankle": "ankle",
                  "{S}Toe": "toe"}, "Left", "Right"),
    },
    signature=frozenset({"Hips", "LHipJoint", "RHipJoint", "lowerback", "LeftCollar", "RightWrist"}),
)

BANDAI_NAMCO_22 = SkeletonFamily(
    name="bandai-namco-22",
    units="cm",
    canonical={
        "Hips": "pelvis", "Spine": "spine", "Chest": "chest", "Neck": "neck", "Head": "head",
        **_sided({"Shoulder_{S}": "collar", "UpperArm_{S}": "shoulder", "LowerArm_{S}": "elbow",
                  "Hand_{S}": "wrist", "UpperLeg_{S}": "hip", "LowerLeg_{S}": "knee",
                  "Foot_{S}": "ankle", "Toes_{S}": "toe"}, "L", "R"),
    },
    signature=frozenset({"joint_Root", "Hips", "UpperArm_L", "LowerLeg_R"}),
)

ICLONE_CMU = SkeletonFamily(
    name="iclone-cmu",
    units="cm",
    canonical={
        "CC_Base_Hip": "pelvis", "CC_Base_Waist": "spine", "CC_Base_Spine01": "chest",
        "CC_Base_Spine02": "chest2", "CC_Base_NeckTwist01": "neck", "CC_Base_Head": "head",
        **_sided({"CC_Base_{S}_Clavicle": "collar", "CC_Base_{S}_Upperarm": "shoulder",
                  "CC_Base_{S}_Forearm": "elbow", "CC_Base_{S}_Hand": "wrist",
                  "CC_Base_{S}_Thigh": "hip", "CC_Base_{S}_Calf": "knee",
                  "CC_Base_{S}_Foot": "ankle", "CC_Base_{S}_ToeBase": "toe"}, "L", "R"),
    },
    signature=frozenset({"CC_Base_Hip", "CC_Base_L_Upperarm", "CC_Base_R_Calf"}),
)

DEEPMIMIC_HUMANOID = SkeletonFamily(
    name="deepmimic-humanoid",
    units="m",
    canonical={
        "root": "pelvis", "chest": "chest", "neck": "neck",
        **{f"{s}_{j}": f"{s}_{j}" for s in ("left", "right")
           for j in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")},
    },
    signature=frozenset({"root", "chest", "neck", "right_hip", "left_knee", "right_elbow"}),
)

FAMILIES = (CMU_31, BANDAI_NAMCO_22, ICLONE_CMU, DEEPMIMIC_HUMANOID)


def detect_family(joint_names) -> SkeletonFamily | None:
    """The known family whose signature joints are all present, or None."""
    names = set(joint_names)
    for family in FAMILIES:
        if family.matches(names):
            return family
    return None


def family_of(joint_names, metadata: dict | None = None) -> SkeletonFamily | None:
    """The family recorded in a motion's metadata (it survives joint selection), else detected."""
    recorded = (metadata or {}).get("skeleton_family")
    if recorded:
        return family_by_name(recorded)
    return detect_family(joint_names)


def family_by_name(name: str) -> SkeletonFamily:
    for family in FAMILIES:
        if family.name == name:
            return family
    raise MotionError(f"unknown skeleton family {name!r} (known: {', '.join(f.name for f in FAMILIES)})")


def unit_scale(units: str) -> float:
    """Metres per unit of ``units``; :class:`MotionError` for an unknown unit."""
    try:
        return UNIT_SCALE[units]
    except KeyError:
        raise MotionError(f"unknown units {units!r} (expected one of {', '.join(UNIT_SCALE)} or auto)") from None


def resolve_units(units: str, joint_names) -> tuple[str, str]:
    """Resolve ``units`` (``auto`` or a unit) to ``(unit, why)`` for a skeleton."""
    if units != "auto":
        unit_scale(units)
        return units, "given"
    family = detect_family(joint_names)
    if family is not None:
        return family.units, f"known source {family.name}"
    return DEFAULT_UNITS, "assumed (unknown skeleton)"
