"""Imitation by the pybullet humanoid.

Each stage: decode inputs -> one library call -> encode outputs (see :mod:`pdbv.workflows.registry`).
"""

from __future__ import annotations

from dataclasses import dataclass

from pdbv.synthesize.humanoid import TrackingParams

from ..registry import Output, StageContext, library_default, library_kwargs, stage


@dataclass
class ImitateParams:
    """Options of ``imitate_motion``; see ``synthesize.humanoid.TrackingParams``.

    Attributes
    ----------
    mode : str
        ``replay``, ``pinned`` or ``free``.
    root_assist : float
        Free mode: cap of the root-assist force, N (0: none).
    sim_rate : float
        Physics steps per second.
    kd_ratio : float
        Velocity gain per unit position gain (DeepMimic's kp are the position gains).
    filmstrip_frames : int
        Frames in the PNG filmstrip.
    retarget : bool
        Retarget a motion of another skeleton (CMU, Bandai Namco, IClone) to the humanoid first.
    """

    mode: str = library_default(TrackingParams, "mode")
    root_assist: float = library_default(TrackingParams, "root_assist")
    sim_rate: float = library_default(TrackingParams, "sim_rate")
    kd_ratio: float = library_default(TrackingParams, "kd_ratio")
    # The stage's own choice: its filmstrip output should show something, where a library
    # call renders nothing unless asked (TrackingParams.filmstrip_frames is 0).
    filmstrip_frames: int = 6
    retarget: bool = True


@stage("imitate_motion", inputs={"motion": "motion|synthesis"},
       outputs={"rollout": "rollout", "tracked": "synthesis", "mcap": "mcap", "filmstrip": "report"},
       params=ImitateParams, version="1")
def imitate_motion(*, motion, params: ImitateParams, ctx: StageContext) -> dict:
    """Track a motion with the pybullet DeepMimic humanoid (DIRECT mode): per-frame link poses
    and errors, the performed motion, an MCAP of FrameTransforms, and a filmstrip."""
    from pdbv.ingest import motion_to_table
    from pdbv.synthesize.humanoid import (
        filmstrip_png,
        on_humanoid,
        rollout_mcap,
        rollout_table,
        track,
        tracked_motion,
    )
    from pdbv.synthesize.retarget import retarget_metrics, retarget_to_humanoid

    extra = {}
    if params.retarget and not on_humanoid(motion):
        source = motion
        labelled = None
        if source.metadata.get("source") == "pdbv capture":  # a derived model: label its limbs first
            from pdbv.capture.model import human_joint_positions

            labelled = human_joint_positions(source)
        motion = retarget_to_humanoid(source, labelled)
        extra = {f"retarget_{k}": v for k, v in retarget_metrics(source, motion, labelled).items()}
    rollout = track(motion, TrackingParams(**library_kwargs(params, TrackingParams),
                                           filmstrip_frames=params.filmstrip_frames))
    metrics = {**rollout.metrics, **extra}
    tracked = tracked_motion(rollout, motion)
    outputs = {
        "rollout": Output(rollout_table(rollout), {"table": "rollout", **metrics}),
        "tracked": Output(motion_to_table(tracked), {"table": "tracked", **metrics}),
        "mcap": Output(rollout_mcap(rollout), {"topic": "/tf", "schema": "foxglove.FrameTransform",
                                              "frames": len(rollout.times)}),
    }
    png = filmstrip_png(rollout, f"{ctx.member or 'motion'}: {params.mode}, joint error "
                                 f"{metrics['mean_joint_error_rad']:.3f} rad") if rollout.images else b""
    outputs["filmstrip"] = Output(png, {"frames": len(rollout.images)}, media_type="image/png")
    return outputs
