"""Ingest and per-motion features: sources into normalized motions, joint-angle features, a summary and its picture.

Each stage: decode inputs -> one library call -> encode outputs (see :mod:`pdbv.workflows.registry`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa

from pdbv.derive.zfunction import z_function
from pdbv.ingest import (
    NormalizeParams,
    bvh_to_motion,
    feature_view,
    features_to_table,
    normalize,
    parse_bvh,
    parse_deepmimic,
    preset_joints,
    table_to_features,
)

from ..registry import Output, StageContext, library_default, stage


@stage("normalize_source", inputs={"source": "bvh|deepmimic"}, outputs={"motion": "motion"},
       params=NormalizeParams, version="2")
def normalize_source(*, source: bytes, params: NormalizeParams, ctx: StageContext) -> dict:
    """Parse a BVH file or DeepMimic clip and normalize it into a motion (metres, quaternions)."""
    meta = ctx.input_metadata["source"]
    path = meta.get("source_path", ctx.input_names["source"])
    if ctx.input_kinds["source"] == "deepmimic":
        motion = parse_deepmimic(source, source=path)
    else:
        motion = bvh_to_motion(parse_bvh(source, source=path), units=params.units)
    # The file's name, not the ingesting machine's path: the table travels, and the source
    # artifact (its digest below) keeps where it came from.
    motion.metadata["source"] = path.replace("\\", "/").rsplit("/", 1)[-1]
    motion.metadata["source_digest"] = ctx.input_digests["source"]
    motion.metadata["labels"] = meta.get("labels", {})
    motion = normalize(motion, params)
    summary = {
        "frames": motion.n_frames,
        "frame_rate": motion.frame_rate,
        "seconds": round(motion.duration, 6),
        "joints": motion.skeleton.n_joints,
        "skeleton_family": motion.metadata.get("skeleton_family"),
        "units": motion.metadata.get("units"),
        "frame_rate_snapped": motion.metadata.get("frame_rate_snapped", False),
        **{f"label_{k}" if k in ("frames", "joints") else k: v for k, v in meta.get("labels", {}).items()},
    }
    return {"motion": Output(motion, summary)}


@dataclass
class FeatureParams:
    """Options of the ``joint_features`` stage.

    Attributes
    ----------
    dofs : str
        Joint preset: ``full``, ``body`` or ``upper-body`` (see ingest.normalize).
    include_root : bool
        Include the roots' rotation and translation (global motion).
    end_effectors : list of str
        End-effector joints (default: hands, feet, head by canonical name).
    """

    dofs: str = "body"
    include_root: bool = False
    end_effectors: list = field(default_factory=list)


@stage("joint_features", inputs={"motion": "motion"}, outputs={"features": "features"},
       params=FeatureParams, version="1")
def joint_features(*, motion, params: FeatureParams, ctx: StageContext) -> dict:
    """Joint angles (exponential map) and end-effector positions of a motion."""
    joints = preset_joints(motion.skeleton, params.dofs, motion.metadata)
    joints = [j for j in joints if motion.skeleton.rotation_order(motion.skeleton.index(j))] or joints
    view = feature_view(motion, joints=joints, include_root=params.include_root,
                        end_effectors=params.end_effectors or None)
    meta = {"frames": int(view.values.shape[0]), "dofs": len(view.dof_names),
            "frame_rate": view.frame_rate, "end_effectors": view.end_effector_names}
    return {"features": Output(features_to_table(view, {"member": ctx.member}), meta)}


@dataclass
class SummaryParams:
    """Options of ``motion_summary`` and ``feature_report``.

    Attributes
    ----------
    lowpass_hz : float
        Low-pass cut-off of the z-function (seed 4.2.2), Hz.
    """

    lowpass_hz: float = library_default(z_function, "lowpass_hz")


def _views(features: list, ctx: StageContext):
    members = ctx.input_names["features"]
    for name, table in zip(members, features, strict=True):
        yield name.rsplit(".", 1)[0], table_to_features(table)


@stage("motion_summary", inputs={"features": "list[features]"}, outputs={"summary": "table"},
       params=SummaryParams, version="1")
def motion_summary(*, features: list, params: SummaryParams, ctx: StageContext) -> dict:
    """Per clip: frames, duration, DOF count, mean z-function and end-effector path lengths."""
    rows = []
    for clip, view in _views(features, ctx):
        z = z_function(view.values, view.frame_rate, params.lowpass_hz)
        steps = np.linalg.norm(np.diff(view.end_effectors, axis=0), axis=-1) if len(view.values) > 1 \
            else np.zeros((0, len(view.end_effector_names)))
        path = dict(zip(view.end_effector_names, steps.sum(axis=0), strict=True))
        rows.append(dict(
            clip=clip, frames=int(view.values.shape[0]), frame_rate=float(view.frame_rate),
            seconds=float((view.values.shape[0] - 1) / view.frame_rate), dofs=len(view.dof_names),
            z_mean=float(z.mean()), z_max=float(z.max()),
            left_hand_path_m=float(path.get("left_wrist", np.nan)),
            right_hand_path_m=float(path.get("right_wrist", np.nan)),
        ))
    table = pa.Table.from_pylist(rows)
    return {"summary": Output(table, {"table": "motion_summary", "clips": len(rows)})}


@stage("feature_report", inputs={"features": "list[features]"}, outputs={"report": "report"},
       params=SummaryParams, version="1")
def feature_report(*, features: list, params: SummaryParams, ctx: StageContext) -> dict:
    """A PNG: each clip's z-function over time (where it pauses) and its hands' paths."""
    from pdbv.derive.report import feature_report_png

    views = list(_views(features, ctx))
    return {"report": Output(feature_report_png(views, params.lowpass_hz), {"clips": len(views)},
                             media_type="image/png")}
