"""Using a vocabulary (seed chapter 6): synthesis, classification, the feedback property.

Each stage: decode inputs -> one library call -> encode outputs (see :mod:`pdbv.workflows.registry`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from pdbv.derive.vocabulary import VocabularyParams
from pdbv.derive.vocabulary import compare_vocabularies as _compare
from pdbv.ingest import feature_view
from pdbv.synthesize.encoding import trajectory_encoding
from pdbv.synthesize.synthesis import concatenation_synthesis, forward_model_synthesis

from ..registry import Output, StageContext, library_default, library_kwargs, stage
from ._common import _by_member, _only


def _vocabulary_models(primitives, transitions, flowfields, flowfield_meta: dict):
    """Flowfield models, initial probabilities and the primitive transition matrix of stored
    tables; the models rebuilt with the ``k`` and ``support_factor`` recorded on the
    flowfields artifact (the library's defaults for vocabularies stored before they were)."""
    from pdbv.derive.vocabulary import Flowfield, trajectories_from_table

    k = int(flowfield_meta.get("k", VocabularyParams.k))
    support_factor = float(flowfield_meta.get("support_factor", VocabularyParams.support_factor))
    models = {p: Flowfield(k, support_factor).fit(traj) for p, (traj, _) in trajectories_from_table(flowfields).items()}
    prims = primitives.to_pylist()
    initial = {r["primitive"]: r["initial_probability"] for r in prims}
    g = max(r["primitive"] for r in prims) + 1
    trans = np.zeros((g, g))
    for r in transitions.to_pylist():
        if r["level"] == 1:
            trans[r["from_primitive"], r["to_primitive"]] = r["probability"]
    return models, initial, trans


def _base_motion(motions: list, ctx: StageContext, clip: str | None):
    by = _by_member(ctx, "motions", motions)
    return by.get(clip) or by[sorted(by)[0]]


def _end_effector_fn(base, dof_names):
    from pdbv.ingest import features_to_motion
    from pdbv.ingest.features import end_effector_indices

    idx, names = end_effector_indices(base)
    hands = [i for i, n in zip(idx, names, strict=True) if n.endswith("wrist")] or idx

    def positions(postures: np.ndarray) -> np.ndarray:
        return features_to_motion(postures, dof_names, base).joint_positions()[:, hands]

    return positions, [n for i, n in zip(idx, names, strict=True) if i in hands]


@dataclass
class SynthesisParams:
    """Options of ``synthesize_motion`` (seed 6.1).

    Attributes
    ----------
    method : str
        ``forward`` (flowfield forward models with an arbitrator) or ``concatenation``.
    frames : int
        Frames to synthesize.
    validity : float
        Concatenation: transition-validity distance (joint-angle units, radians).
    end_progress : float
        Forward: progress at which a primitive has reached its flowfield's end.
    seed : int
    speed : str
        Forward: ``local`` (step by the local flowfield gradient) or ``previous`` (the
        seed's previous-step length).
    max_jump : float
        Forward: at a switch, jump at most this far (radians) to the successor's nearest
        start when its flowfield does not cover the posture (0: a dead end instead).
    restart : bool
        Forward: at a dead end start a new performance instead of stopping (each counted).
    frame_rate : float or None
        Frame rate of the result (default: the source motions').
    """

    method: str = "forward"
    frames: int = 1000
    validity: float = library_default(concatenation_synthesis, "validity")
    end_progress: float = library_default(forward_model_synthesis, "end_progress")
    seed: int = library_default(forward_model_synthesis, "seed")
    speed: str = library_default(forward_model_synthesis, "speed")
    max_jump: float = library_default(forward_model_synthesis, "max_jump")
    restart: bool = library_default(forward_model_synthesis, "restart")
    frame_rate: float | None = None


@stage("synthesize_motion",
       inputs={"primitives": "list[vocabulary]", "transitions": "list[vocabulary]", "flowfields": "list[vocabulary]",
               "motions": "list[motion]"},
       outputs={"motion": "synthesis", "report": "report"}, params=SynthesisParams, version="1")
def synthesize_motion(*, primitives, transitions, flowfields, motions, params: SynthesisParams, ctx: StageContext):
    """Synthesize a motion from a vocabulary: a posture per frame and its active primitive."""
    from pdbv.ingest import features_to_motion, motion_to_table
    from pdbv.synthesize.errors import SynthesizeError
    from pdbv.synthesize.report import end_effector_report

    prim_meta = _only(ctx.input_metadata["primitives"], "primitives")
    prim_t, trans_t, flow_t = (_only(primitives, "primitives"), _only(transitions, "transitions"),
                               _only(flowfields, "flowfields"))
    models, initial, trans = _vocabulary_models(prim_t, trans_t, flow_t,
                                                _only(ctx.input_metadata["flowfields"], "flowfields"))
    if params.method == "forward":
        result = forward_model_synthesis(models, initial, trans, params.frames,
                                         **library_kwargs(params, forward_model_synthesis))
    elif params.method == "concatenation":
        result = concatenation_synthesis({p: m.trajectories_ for p, m in models.items()}, initial, trans,
                                         params.frames, validity=params.validity, seed=params.seed)
    else:
        raise SynthesizeError(f"unknown synthesis method {params.method!r} (forward, concatenation)")
    dof_names = prim_meta["dof_names"]
    base = _base_motion(motions, ctx, prim_meta.get("skeleton_clip"))
    rate = params.frame_rate or base.frame_rate
    motion = features_to_motion(result.postures, dof_names, base, frame_rate=rate)
    motion.metadata["steps"].append(f"{params.method} synthesis of {result.n_frames} frames")
    table = motion_to_table(motion)
    table = table.append_column("primitive", pa.array(result.primitive.astype(np.int32)))
    positions, names = _end_effector_fn(base, dof_names)
    png = end_effector_report(np.arange(result.n_frames) / rate, positions(result.postures), names, result.primitive,
                              f"{params.method} synthesis: {result.n_frames} frames, {len(result.switches)} primitives"
                              + (f"; dead end at frame {result.dead_end['frame']}" if result.dead_end else ""))
    counts = result.transition_counts(len(trans))
    meta = {"table": "synthesis", "frames": result.n_frames, "requested_frames": params.frames,
            "method": params.method, "dead_end": result.dead_end, "switches": len(result.switches),
            "jumps": len(result.jumps), "max_jump": max((d for _, d in result.jumps), default=0.0),
            "restarts": len(result.dead_ends) if params.restart else 0,
            "first_dead_ends": result.dead_ends[:5],
            "jerk": result.jerk(rate), "transition_counts": counts.tolist(), "frame_rate": rate}
    return {"motion": Output(table, meta), "report": Output(png, {"frames": result.n_frames}, media_type="image/png")}


@dataclass
class ClassifyParams:
    """Options of ``classify_motion`` (seed 6.2).

    Attributes
    ----------
    interval : int
        Decision interval, frames.
    horizon : int
        Prediction horizon, frames.
    space : str
        ``hands`` (end-effector positions, the seed's match) or ``joints``.
    """

    interval: int = library_default(trajectory_encoding, "interval")
    horizon: int = library_default(trajectory_encoding, "horizon")
    space: str = "hands"


@stage("classify_motion",
       inputs={"primitives": "list[vocabulary]", "flowfields": "list[vocabulary]", "motion": "motion|synthesis",
               "motions": "list[motion]", "exemplars": "list[vocabulary]"},
       outputs={"encoding": "table", "encoded": "synthesis", "report": "report"}, params=ClassifyParams, version="2")
def classify_motion(*, primitives, flowfields, motion, motions, exemplars, params: ClassifyParams, ctx: StageContext):
    """Trajectory encoding of a motion by a vocabulary: per-interval primitive labels, match
    scores, the controller string and the encoded trajectory; which primitives and
    behaviours won, and the activity label their exemplars carry where the takes have one."""
    from pdbv.ingest import features_to_motion, motion_to_table
    from pdbv.synthesize.encoding import controller_encoding
    from pdbv.synthesize.errors import SynthesizeError
    from pdbv.synthesize.report import end_effector_report

    prim_meta = _only(ctx.input_metadata["primitives"], "primitives")
    dof_names = prim_meta["dof_names"]
    models, _, _ = _vocabulary_models(_only(primitives, "primitives"), _empty_transitions(),
                                      _only(flowfields, "flowfields"),
                                      _only(ctx.input_metadata["flowfields"], "flowfields"))
    names = [n.rsplit(".", 1)[0] for n in dof_names[::3]]
    try:
        view = feature_view(motion, joints=names, include_root=any(n.endswith(".tx") for n in dof_names))
    except Exception as exc:
        raise SynthesizeError(f"the motion lacks the vocabulary's joints ({exc})") from None
    if view.dof_names != dof_names:
        raise SynthesizeError("the motion's features do not match the vocabulary's DOF")
    base = _base_motion(motions, ctx, prim_meta.get("skeleton_clip"))
    positions, ee_names = _end_effector_fn(base, dof_names)
    if params.space not in ("hands", "joints"):
        raise SynthesizeError(f"space must be hands or joints, got {params.space!r}")
    enc = trajectory_encoding(view.values, models, params.interval, params.horizon,
                              positions if params.space == "hands" else None)
    controller = controller_encoding(enc.labels)
    observed_ee = positions(view.values)
    encoded_ee = positions(enc.encoded)
    per_frame = np.full(len(view.values), -1)
    for s, lab in zip(enc.starts, enc.labels, strict=True):
        per_frame[s:s + params.interval] = lab
    predicted = per_frame >= 0
    # Over the predicted frames only: unpredicted ones copy the observation and would read as 0 cm.
    error_cm = float(np.mean(np.linalg.norm(encoded_ee[predicted] - observed_ee[predicted], axis=-1)) * 100) \
        if predicted.any() else None
    rows = {"start": enc.starts.astype(np.int64), "primitive": enc.labels.astype(np.int64),
            "score": [float(np.min(r)) if np.isfinite(r).any() else float("nan") for r in enc.scores]}
    encoded_motion = features_to_motion(enc.encoded, dof_names, motion)
    table = motion_to_table(encoded_motion).append_column("primitive", pa.array(per_frame.astype(np.int32)))
    error_text = f"{error_cm:.1f} cm" if error_cm is not None else "n/a (nothing predicted)"
    png = end_effector_report(np.arange(len(per_frame)) / motion.frame_rate, encoded_ee, ee_names, per_frame,
                              f"trajectory encoding: controller {controller[:20]}{'...' if len(controller) > 20 else ''};"
                              f" end-effector error {error_text}", reference=observed_ee)
    winners, label, votes = _classification_summary(enc.labels, _only(primitives, "primitives"),
                                                    _only(exemplars, "exemplars"), ctx.input_metadata["motions"],
                                                    ctx.input_names["motions"])
    meta = {"table": "encoding", "controller": controller, "end_effector_error_cm": error_cm,
            "unknown_intervals": int(np.sum(enc.labels < 0)), "intervals": int(len(enc.labels)),
            "winners": winners, "label": label, "label_votes": votes}
    return {"encoding": Output(pa.table(rows), meta), "encoded": Output(table, {"table": "encoded", **meta}),
            "report": Output(png, {"end_effector_error_cm": error_cm}, media_type="image/png")}


def _classification_summary(labels, primitives: pa.Table, exemplars: pa.Table, motion_meta: list, motion_names: list):
    """The winning primitives (intervals won, top meta-level behaviour, their exemplars'
    labels) and the activity label: the exemplar label with the most won intervals behind it."""
    from collections import Counter

    prims = {r["primitive"]: r for r in primitives.to_pylist()}
    levels = sorted((c for c in primitives.column_names if c.startswith("level")), key=lambda c: int(c[5:]))
    clip_label = {}
    for name, meta in zip(motion_names, motion_meta, strict=True):
        if meta.get("label"):
            clip_label[name.rsplit(".", 1)[0]] = str(meta["label"])
            clip_label[name] = str(meta["label"])
    by_primitive: dict[int, Counter] = {}
    for r in exemplars.to_pylist():
        lab = clip_label.get(r["clip"]) or clip_label.get(str(r["clip"]).rsplit(".", 1)[0])
        if lab:
            by_primitive.setdefault(int(r["primitive"]), Counter())[lab] += 1
    won = Counter(int(x) for x in labels if x >= 0)
    winners, votes = [], Counter()
    for p, n in won.most_common():
        row = prims.get(p, {})
        exemplar_labels = by_primitive.get(p, Counter())
        winners.append({"primitive": p, "intervals": n, "behaviour": row.get(levels[-1]) if levels else None,
                        "behaviour_level": int(levels[-1][5:]) if levels else None,
                        "labels": dict(exemplar_labels.most_common())})
        total = sum(exemplar_labels.values())
        for lab, c in exemplar_labels.items():
            votes[lab] += n * c / total
    label = votes.most_common(1)[0][0] if votes else None
    return winners, label, {k: round(v, 3) for k, v in votes.most_common()}


def _empty_transitions():
    return pa.table({"level": pa.array([], pa.int64()), "from_primitive": pa.array([], pa.int64()),
                     "to_primitive": pa.array([], pa.int64()), "probability": pa.array([], pa.float64())})


@dataclass
class CompareParams:
    """Options of ``compare_vocabularies`` (the feedback property, seed 5.2.5).

    Attributes
    ----------
    match_distance : float or None
        A derived primitive matches an original one when their mean trajectories are closer
        than this (radians, RMS over samples and DOF); None: the original vocabulary's median
        nearest-neighbour distance between its own primitives.
    """

    match_distance: float | None = library_default(_compare, "match_distance")


@stage("compare_vocabularies",
       inputs={"primitives": "list[vocabulary]", "transitions": "list[vocabulary]", "flowfields": "list[vocabulary]",
               "derived_primitives": "vocabulary", "derived_transitions": "vocabulary", "derived_flowfields": "vocabulary"},
       outputs={"comparison": "table"}, params=CompareParams, version="1")
def compare_vocabularies(*, primitives, transitions, flowfields, derived_primitives, derived_transitions,
                         derived_flowfields, params: CompareParams, ctx: StageContext) -> dict:
    """The feedback property: does a vocabulary derived from synthesized motion resemble the
    original? Numbers of primitives, matched primitives (mean trajectories), transitions kept."""
    row = _compare(_only(flowfields, "flowfields"), _only(transitions, "transitions"), derived_flowfields,
                  derived_transitions, params.match_distance)
    return {"comparison": Output(pa.Table.from_pylist([row]), {"table": "feedback", **row})}
