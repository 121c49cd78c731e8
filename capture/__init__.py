"""Markerless motion capture from multi-camera sessions.

Owns: silhouettes by background subtraction (:mod:`capture.silhouettes`), voxel carving
through a voxel-to-pixel lookup table (:mod:`capture.carving`), synthetic capture sessions
with ground truth (:mod:`capture.body`, :mod:`capture.synthetic`) and their pictures
(:mod:`capture.report`); then nonlinear spherical shells, the kinematic model and its motion,
and model-based tracking through contact (:mod:`capture.tracking`); relative localization of
body-worn sensors from their pairwise readings (:mod:`capture.sensors`, seed A.2).
Pure compute over arrays; sessions are read by :func:`ingest.read_session`.
"""

from .body import CapsuleBody, capsule_body, occupancy
from .carving import (
    LookupTable,
    VolumeSequence,
    VoxelGrid,
    build_lookup_table,
    carve,
    lookup_digest,
    occupancy_iou,
    occupied_points,
    point_cloud_ply,
)
from .sensors import (
    SensorLocalizationParams,
    SensorReadingParams,
    localize,
    localize_sequence,
    procrustes,
    simulate_readings,
)
from .silhouettes import BackgroundModel, SilhouetteParams, clean_mask, session_silhouettes
from .synthetic import SyntheticRig, SyntheticSession, render_session, rig_cameras
from .tracking import (
    BodyModel,
    VolumeTrack,
    VolumeTrackingParams,
    motion_from_track,
    proportional_model,
    track_volumes,
)

__all__ = [
    "BackgroundModel", "CapsuleBody", "LookupTable", "SilhouetteParams", "SyntheticRig", "SyntheticSession",
    "VolumeSequence", "VoxelGrid", "build_lookup_table", "capsule_body", "carve", "clean_mask", "lookup_digest",
    "occupancy", "occupancy_iou", "occupied_points", "point_cloud_ply", "render_session", "rig_cameras", "session_silhouettes",
    "BodyModel", "VolumeTrack", "VolumeTrackingParams", "motion_from_track", "proportional_model", "track_volumes",
    "SensorLocalizationParams", "SensorReadingParams", "localize", "localize_sequence", "procrustes",
    "simulate_readings",
]
