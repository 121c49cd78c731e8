"""Motion formats and the canonical motion model.

Owns: the :class:`Motion` / :class:`Skeleton` model and forward kinematics; BVH reading
and writing; normalization (units, quaternions, resampling, DOF selection, canonical
joint names) and the Parquet ``motion`` table; the joint-angle feature view for derive;
DeepMimic clips; manual segmentation (``.seg``) files; label manifests; capture sessions
(MCAP) and camera calibrations. No compute beyond
forward kinematics and resampling, and nothing else of pdbv imported.
"""

from .bvh import (
    BvhFile,
    BvhJoint,
    bvh_to_motion,
    format_bvh,
    load_bvh,
    motion_to_bvh,
    parse_bvh,
    read_bvh,
    snap_frame_rate,
    write_bvh,
)
from .camera import Camera, calibration_from_opencv
from .deepmimic import deepmimic_clips, humanoid_skeleton, parse_deepmimic, read_deepmimic
from .errors import (
    BvhDataError,
    BvhSyntaxError,
    DeepMimicError,
    IngestError,
    ManifestError,
    MissingCalibrationError,
    MotionError,
    NotTextError,
    SegFileError,
    SessionCorruptError,
    SessionError,
    SessionMismatchError,
    SessionTruncatedError,
    UnknownEncodingError,
    UnsupportedError,
)
from .features import (
    FeatureView,
    body_frame_view,
    body_size,
    canonical_joint_positions,
    exponential_map,
    feature_view,
    features_to_motion,
    features_to_table,
    heading_angles,
    rotation_vectors_to_quaternions,
    table_to_features,
)
from .manifest import labels_for, read_manifest
from .motion import EndSite, Motion, Skeleton, continuous_quaternions
from .normalize import (
    DOF_PRESETS,
    NormalizeParams,
    canonical_names,
    drop_global_motion,
    normalize,
    preset_joints,
    resample,
    select_joints,
)
from .parquet import motion_to_table, table_to_motion
from .seg import Segment, check_segments, format_seg, parse_seg, read_seg, write_seg
from .sensor_session import (
    SensorSession,
    SensorSessionError,
    read_sensor_session,
    write_sensor_session,
)
from .session import CaptureSession
from .session_reader import read_session
from .session_writer import write_session
from .skeletons import FAMILIES, UNIT_SCALE, SkeletonFamily, detect_family

__all__ = [
    "DOF_PRESETS", "FAMILIES", "UNIT_SCALE", "BvhDataError", "BvhFile", "BvhJoint",
    "BvhSyntaxError", "DeepMimicError", "EndSite", "FeatureView", "IngestError",
    "ManifestError", "Motion", "MotionError", "NormalizeParams", "NotTextError", "SegFileError",
    "Segment", "Skeleton", "SkeletonFamily", "UnsupportedError", "bvh_to_motion",
    "canonical_joint_positions", "canonical_names", "check_segments", "continuous_quaternions", "deepmimic_clips",
    "body_frame_view", "body_size", "detect_family", "drop_global_motion", "exponential_map", "feature_view", "heading_angles", "features_to_motion", "features_to_table",
    "rotation_vectors_to_quaternions", "table_to_features", "format_bvh",
    "format_seg", "humanoid_skeleton", "labels_for", "load_bvh", "motion_to_bvh",
    "motion_to_table", "normalize", "parse_bvh", "parse_deepmimic", "parse_seg",
    "preset_joints", "read_bvh", "read_deepmimic", "read_manifest", "read_seg", "resample",
    "select_joints", "snap_frame_rate", "table_to_motion", "write_bvh", "write_seg",
    "Camera", "CaptureSession", "MissingCalibrationError", "SessionCorruptError", "SessionError",
    "SessionMismatchError", "SessionTruncatedError", "UnknownEncodingError", "calibration_from_opencv",
    "read_session", "write_session",
    "SensorSession", "SensorSessionError", "read_sensor_session", "write_sensor_session",
]
