"""The built-in stages: thin, pure bindings of package functions to workflow inputs and outputs.

Each stage is one registered function (see :mod:`workflows.registry`). Later capabilities
(segmentation, embeddings, vocabularies, capture, synthesis) add theirs here.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa

from pdbv.capture.nss import NonlinearSphericalShells
from pdbv.capture.silhouettes import SilhouetteParams
from pdbv.capture.synthetic import SyntheticRig
from pdbv.derive.vocabulary import VocabularyParams
from pdbv.ingest import (
    NormalizeParams,
    bvh_to_motion,
    canonical_joint_positions,
    feature_view,
    features_to_table,
    normalize,
    parse_bvh,
    parse_deepmimic,
    preset_joints,
    table_to_features,
)
from pdbv.synthesize.humanoid import KD_RATIO

from .registry import Output, StageContext, stage


@stage("normalize_source", inputs={"source": "bvh|deepmimic"}, outputs={"motion": "motion"},
       params=NormalizeParams, version="1")
def normalize_source(*, source: bytes, params: NormalizeParams, ctx: StageContext) -> dict:
    """Parse a BVH file or DeepMimic clip and normalize it into a motion (metres, quaternions)."""
    meta = ctx.input_metadata["source"]
    path = meta.get("source_path", ctx.input_names["source"])
    if ctx.input_kinds["source"] == "deepmimic":
        motion = parse_deepmimic(source, source=path)
    else:
        motion = bvh_to_motion(parse_bvh(source, source=path), units=params.units)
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

    lowpass_hz: float = 3.0


def _views(features: list, ctx: StageContext):
    members = ctx.input_names["features"]
    for name, table in zip(members, features, strict=True):
        yield name.rsplit(".", 1)[0], table_to_features(table)


@stage("motion_summary", inputs={"features": "list[features]"}, outputs={"summary": "table"},
       params=SummaryParams, version="1")
def motion_summary(*, features: list, params: SummaryParams, ctx: StageContext) -> dict:
    """Per clip: frames, duration, DOF count, mean z-function and end-effector path lengths."""
    from pdbv.derive.zfunction import z_function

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
    from pdbv.derive.zfunction import z_function
    from pdbv.ingest.figures import png_bytes, pyplot

    plt = pyplot()

    views = list(_views(features, ctx))
    fig, axes = plt.subplots(len(views), 2, figsize=(12, 2.2 * len(views) + 0.6), squeeze=False,
                             gridspec_kw={"width_ratios": [3, 1]})
    for row, (clip, view) in enumerate(views):
        z = z_function(view.values, view.frame_rate, params.lowpass_hz)
        t = np.arange(len(z)) / view.frame_rate
        ax = axes[row, 0]
        ax.plot(t, z, lw=1.0, color="tab:blue")
        ax.axhline(2 * z.mean(), color="tab:red", lw=0.8, ls="--", label="2 x mean (seed threshold)")
        ax.set_title(f"{clip}: z-function, {len(view.dof_names)} DOF, {view.frame_rate:g} fps", fontsize=9, loc="left")
        ax.set_ylabel("rad²/s²", fontsize=8)
        ax.tick_params(labelsize=7)
        if row == len(views) - 1:
            ax.set_xlabel("time (s)", fontsize=8)
        if row == 0:
            ax.legend(fontsize=7, loc="upper right")
        ax2 = axes[row, 1]
        for e, name in enumerate(view.end_effector_names):
            if name.endswith("wrist"):
                ax2.plot(view.end_effectors[:, e, 0], view.end_effectors[:, e, 1], lw=0.8, label=name)
        ax2.set_aspect("equal", adjustable="datalim")
        ax2.set_title("hand paths, front view (x, y; m)", fontsize=8)
        if row == 0:
            ax2.legend(fontsize=6, loc="best")
        ax2.tick_params(labelsize=6)
    fig.suptitle(f"{len(views)} motions: joint-angle speed (z-function) and hand paths", fontsize=11)
    fig.tight_layout()
    return {"report": Output(png_bytes(fig), {"clips": len(views)}, media_type="image/png")}


# -- derive: segmentation, embeddings, groups ----------------------------------------------

@dataclass
class SegmentParams:
    """Options of the ``segment_motion`` stage (seed 4.2).

    Attributes
    ----------
    method : str
        ``zfunction`` or ``kinematic-centroid``.
    dofs : str
        Joint preset whose angles feed the z-function (``body``, ``upper-body``, ``full``).
    lowpass_hz, threshold_stat, threshold_factor :
        Z-function options (seed: 2 x mean).
    substructures : list of str
        Kinematic-centroid substructures in processing order (seed: right arm, left arm).
    tau : float
        Kinematic-centroid distance threshold, metres.
    epsilon : int
        Kinematic-centroid window half-width, frames.
    idle_pass : bool
        Kinematic-centroid final idle-detection pass.
    min_length : int
        Shortest segment, frames.
    """

    method: str = "kinematic-centroid"
    dofs: str = "body"
    lowpass_hz: float = 3.0
    threshold_stat: str = "mean"
    threshold_factor: float = 2.0
    substructures: list = field(default_factory=lambda: ["right_arm", "left_arm"])
    tau: float = 0.1
    epsilon: int = 10
    idle_pass: bool = False
    min_length: int = 5


@stage("segment_motion", inputs={"motion": "motion|synthesis"}, outputs={"segments": "segments"},
       params=SegmentParams, version="1")
def segment_motion(*, motion, params: SegmentParams, ctx: StageContext) -> dict:
    """Segment one clip by z-function or kinematic centroid (clip ends are boundaries)."""
    from pdbv.derive.segmentation import (
        KinematicCentroidParams,
        ZFunctionParams,
        segment_kinematic_centroid,
        segment_zfunction,
    )

    clip = ctx.member or "clip"
    extra = {}
    if params.method == "zfunction":
        joints = preset_joints(motion.skeleton, params.dofs, motion.metadata)
        view = feature_view(motion, joints=joints, include_root=False)
        zp = ZFunctionParams(params.lowpass_hz, params.threshold_stat, params.threshold_factor, params.min_length)
        intervals, z, threshold = segment_zfunction(clip, view.values, motion.frame_rate, zp)
        extra = {"threshold": threshold, "z_mean": float(z.mean())}
    elif params.method == "kinematic-centroid":
        kp = KinematicCentroidParams(list(params.substructures), params.tau, params.epsilon, params.min_length,
                                     params.idle_pass)
        ee = feature_view(motion).end_effectors if params.idle_pass else None
        intervals = segment_kinematic_centroid(clip, canonical_joint_positions(motion), motion.frame_rate, kp, ee)
    else:
        from pdbv.derive.errors import DeriveError

        raise DeriveError(f"unknown segmentation method {params.method!r} (zfunction, kinematic-centroid)")
    from dataclasses import asdict

    table = _segments_table(intervals, params.method, asdict(params))
    meta = {"table": "segments", "segments": len(intervals), "frames": motion.n_frames,
            "mean_length": float(np.mean([iv.length for iv in intervals])), **extra}
    return {"segments": Output(table, meta)}


@dataclass
class ManualSegmentParams:
    """Options of ``segment_manual``: none; the ``.seg`` file is the segmentation."""


@stage("segment_manual", inputs={"motion": "motion", "seg": "seg"}, outputs={"segments": "segments"},
       params=ManualSegmentParams, version="1")
def segment_manual_stage(*, motion, seg: bytes, params, ctx: StageContext) -> dict:
    """Segments from a manual ``.seg`` file (seed 4.2.1), checked against the clip's frames."""
    from pdbv.derive.segmentation import segment_manual
    from pdbv.ingest import parse_seg

    source = ctx.input_metadata["seg"].get("source_path", ctx.input_names["seg"])
    intervals = segment_manual(ctx.member or "clip", motion.n_frames, parse_seg(seg, source=source))
    return {"segments": Output(_segments_table(intervals, "manual"),
                               {"table": "segments", "segments": len(intervals), "frames": motion.n_frames,
                                "mean_length": float(np.mean([iv.length for iv in intervals]))})}


def _segments_table(intervals, method: str, parameters: dict | None = None) -> pa.Table:
    import json

    return pa.table({
        "clip": [iv.clip for iv in intervals], "start": [iv.start for iv in intervals],
        "end": [iv.end for iv in intervals], "method": [method] * len(intervals),
        "parameters": [json.dumps(parameters or {}, sort_keys=True)] * len(intervals),
    })


@dataclass
class EmbedParams:
    """Options of the ``embed_segments`` stage (seed 3.3.5, 4.2, 5.1).

    Attributes
    ----------
    method : str
        ``st-isomap`` (sequentially segmented), ``isomap`` (spatial) or ``pca``.
    dofs : str
        Joint preset of the segment features (``upper-body``, ``body``, ``full``).
    include_root : bool
        Include global position and orientation (the seed's 48 vs 42 DOF).
    length : int
        Time-normalization samples per segment, l (seed: 100).
    n_neighbors : int
        K (seed: 5).
    c_ctn, c_atn : float
        Seed: 10 and 1.
    n_components : int
        Seed: 15.
    components : str
        ``link`` or ``separate`` for disconnected graphs.
    landmarks : int or None
        Landmark MDS with this many MaxMin landmarks (None: exact shortest paths and MDS).
    """

    method: str = "st-isomap"
    dofs: str = "body"
    include_root: bool = False
    length: int = 100
    n_neighbors: int = 5
    c_ctn: float = 10.0
    c_atn: float = 1.0
    n_components: int = 15
    components: str = "link"
    landmarks: int | None = None


def _by_member(ctx: StageContext, name: str, values: list) -> dict:
    return dict(zip(ctx.input_members[name], values, strict=True))


def segment_matrix(motions: dict, segments: dict, dofs: str, include_root: bool, length: int):
    """Time-normalized segments of every clip, in clip order then time order.

    Returns the (N_s, length * D) matrix, the clip of each segment, starts, ends, the DOF
    names, and the feature views by clip.
    """
    from pdbv.derive.errors import DeriveError
    from pdbv.derive.segmentation import Interval
    from pdbv.derive.timenorm import time_normalize

    rows, clip_col, start_col, end_col, views = [], [], [], [], {}
    dof_names = None
    for member, table in sorted(segments.items()):
        if member not in motions:
            raise DeriveError(f"segments of {member!r} have no motion")
        motion = motions[member]
        joints = preset_joints(motion.skeleton, dofs, motion.metadata)
        view = feature_view(motion, joints=joints, include_root=include_root)
        if dof_names is not None and view.dof_names != dof_names:
            raise DeriveError(f"clip {member!r} has DOF {view.dof_names[:3]}... unlike the other clips "
                              f"({dof_names[:3]}...): derive needs one skeleton per dataset")
        dof_names = view.dof_names
        views[member] = view
        ivs = [Interval(member, a, b) for a, b in zip(table.column("start").to_pylist(),
                                                      table.column("end").to_pylist(), strict=True)]
        matrix, _ = time_normalize(view.values, ivs, length, view.dof_names)
        rows.append(matrix)
        clip_col += [member] * len(ivs)
        start_col += [iv.start for iv in ivs]
        end_col += [iv.end for iv in ivs]
    if not rows:
        raise DeriveError("no segments to embed")
    return np.vstack(rows), np.array(clip_col), start_col, end_col, dof_names, views


@stage("embed_segments", inputs={"motions": "list[motion|synthesis]", "segments": "list[segments]"},
       outputs={"embedding": "embedding", "distances": "array"}, params=EmbedParams, version="1")
def embed_segments(*, motions: list, segments: list, params: EmbedParams, ctx: StageContext) -> dict:
    """Time-normalize every segment of the dataset (one stream; clips are hard boundaries)
    and embed them with segmented ST-Isomap, spatial Isomap or PCA."""
    from dataclasses import asdict

    from pdbv.derive.isomap import embed

    X, clips, start_col, end_col, dof_names, _ = segment_matrix(
        _by_member(ctx, "motions", motions), _by_member(ctx, "segments", segments), params.dofs,
        params.include_root, params.length)
    clip_col = clips.tolist()
    kwargs = dict(n_components=params.n_components)
    if params.method == "st-isomap":
        kwargs.update(n_neighbors=params.n_neighbors, c_ctn=params.c_ctn, c_atn=params.c_atn,
                      components=params.components, landmarks=params.landmarks)
    elif params.method == "isomap":
        kwargs.update(n_neighbors=params.n_neighbors, components=params.components, landmarks=params.landmarks)
    model = embed(params.method, X, clips, **kwargs)
    Y = model.embedding_
    cols = {"segment": np.arange(len(Y)), "clip": clip_col, "start": start_col, "end": end_col}
    cols.update({f"y{k}": Y[:, k] for k in range(Y.shape[1])})
    meta = {"table": "embedding", "method": params.method, "segments": int(len(Y)), "dofs": len(dof_names or []),
            "parameters": asdict(params), "dof_names": dof_names,
            "eigenvalues": [float(v) for v in model.eigenvalues_],
            "residual_variance": float(getattr(model, "residual_variance_", float("nan")))
            if hasattr(model, "residual_variance_") else None,
            "graph_components": int(getattr(model, "n_graph_components_", 1)),
            "ctn_pairs": int(len(getattr(model, "ctn_pairs_", []))),
            "linked_edges": len(getattr(model, "linked_edges_", []))}
    arrays = {"eigenvalues": np.asarray(model.eigenvalues_), "embedding": Y}
    if getattr(model, "dist_matrix_", None) is not None:
        arrays["geodesic"] = model.dist_matrix_
    if getattr(model, "landmark_indices_", None) is not None:
        arrays["landmarks"] = model.landmark_indices_
        arrays["landmark_distances"] = model.landmark_distances_
    if getattr(model, "ctn_pairs_", None) is not None:
        arrays["ctn_pairs"] = model.ctn_pairs_
    return {"embedding": Output(pa.table(cols), meta), "distances": Output(arrays, {"method": params.method})}


@dataclass
class GroupParams:
    """Options of the ``group_segments`` stage (seed 4.3, 4.5).

    Attributes
    ----------
    c_sap : float
        Sweep-and-prune separation as a fraction of the embedding's bounding-box diagonal
        (seed: 0.01).
    eps : float or None
        An absolute separation instead.
    meta_levels : int
        Meta levels above the primitives (0 for none).
    meta_components, meta_c_ctn, meta_c_atn :
        Seed: 5, 30, 500.
    meta_c_sap : float
    """

    c_sap: float = 0.01
    eps: float | None = None
    meta_levels: int = 3
    meta_components: int = 5
    meta_c_ctn: float = 30.0
    meta_c_atn: float = 500.0
    meta_c_sap: float = 0.05


@stage("group_segments", inputs={"embedding": "embedding", "distances": "array"},
       outputs={"groups": "groups", "transitions": "table", "report": "report"}, params=GroupParams, version="1")
def group_segments(*, embedding, distances, params: GroupParams, ctx: StageContext) -> dict:
    """Sweep-and-prune primitive groups, their transition model, meta levels, and a picture."""
    from pdbv.derive.grouping import MetaLevels, sap_epsilon, sweep_and_prune, transition_model
    from pdbv.derive.report import derivation_report

    ycols = sorted((c for c in embedding.column_names if c.startswith("y") and c[1:].isdigit()), key=lambda c: int(c[1:]))
    Y = np.column_stack([embedding.column(c).to_numpy() for c in ycols])
    clips = np.array(embedding.column("clip").to_pylist())
    eps = sap_epsilon(Y, params.c_sap, params.eps)
    labels = sweep_and_prune(Y, eps)
    model = transition_model(labels, clips)
    levels = [labels]
    level_info = []
    if params.meta_levels > 0 and labels.max() > 0:
        meta = MetaLevels(params.meta_levels, params.meta_components, params.meta_c_ctn, params.meta_c_atn,
                          params.meta_c_sap).fit(Y, labels, clips)
        for lv in meta.levels_:
            levels.append(lv.labels)
            level_info.append({"level": lv.level, "groups": lv.n_groups, "converged": lv.converged})
    cols = {"segment": embedding.column("segment").to_numpy(), "clip": clips.tolist(),
            "start": embedding.column("start").to_numpy(), "end": embedding.column("end").to_numpy()}
    for k, lab in enumerate(levels, 1):
        cols[f"level{k}"] = lab
    trans_rows = []
    for k, lab in enumerate(levels, 1):
        tm = model if k == 1 else transition_model(lab, clips)
        for a, b in zip(*np.nonzero(tm.counts), strict=True):
            trans_rows.append({"level": k, "from_group": int(a), "to_group": int(b), "count": int(tm.counts[a, b]),
                               "probability": float(tm.probabilities[a, b])})
    png = derivation_report(Y, labels, clips, distances.get("geodesic"), distances.get("ctn_pairs"),
                            model.probabilities, f"{embedding.num_rows} segments -> {labels.max() + 1} primitives",
                            levels)
    from dataclasses import asdict

    meta = {"table": "groups", "primitives": int(labels.max() + 1), "eps": eps, "levels": level_info,
            "parameters": asdict(params),
            "initial": [float(v) for v in model.initial]}
    return {"groups": Output(pa.table(cols), meta),
            "transitions": Output(pa.Table.from_pylist(trans_rows) if trans_rows else
                                  pa.table({"level": [], "from_group": [], "to_group": [], "count": [], "probability": []}),
                                  {"table": "group_transitions"}),
            "report": Output(png, {"primitives": int(labels.max() + 1)}, media_type="image/png")}


@dataclass
class FrameEmbedParams:
    """Options of ``embed_frames``: sequentially continuous ST-Isomap (seed 3.3.4).

    Attributes
    ----------
    dofs : str
    include_root : bool
    n_neighbors, n_components, window, eps_tv, c_ctn, c_atn :
        See ``derive.isomap.ContinuousSTIsomap``.
    landmarks : str or int
        ``auto`` or a number of MaxMin landmarks (above ``exact_max`` frames).
    exact_max : int
    store_distances : bool
        Keep the (landmark) geodesic distances in the ``distances`` artifact (M x N floats).
    """

    dofs: str = "upper-body"
    include_root: bool = False
    n_neighbors: int = 5
    n_components: int = 15
    window: int = 5
    eps_tv: int = 15
    c_ctn: float = 10.0
    c_atn: float = 1.0
    landmarks: str | int = "auto"
    exact_max: int = 3000
    store_distances: bool = False


@stage("embed_frames", inputs={"motions": "list[motion]"}, outputs={"embedding": "embedding", "distances": "array"},
       params=FrameEmbedParams, version="1")
def embed_frames(*, motions: list, params: FrameEmbedParams, ctx: StageContext) -> dict:
    """Embed every frame of the dataset (one stream; clips are hard boundaries) with
    sequentially continuous ST-Isomap and Landmark MDS."""
    from pdbv.derive.isomap import ContinuousSTIsomap

    parts, clip_col, frame_col = [], [], []
    for member, motion in sorted(_by_member(ctx, "motions", motions).items()):
        joints = preset_joints(motion.skeleton, params.dofs, motion.metadata)
        view = feature_view(motion, joints=joints, include_root=params.include_root)
        parts.append(view.values)
        clip_col += [member] * len(view.values)
        frame_col += list(range(len(view.values)))
    X = np.vstack(parts)
    clips = np.array(clip_col)
    landmarks = params.landmarks if params.landmarks == "auto" else int(params.landmarks)
    model = ContinuousSTIsomap(params.n_neighbors, params.n_components, params.window, params.eps_tv, params.c_ctn,
                               params.c_atn, landmarks, params.exact_max).fit(X, clips)
    Y = model.embedding_
    cols = {"frame": frame_col, "clip": clip_col, **{f"y{k}": Y[:, k] for k in range(Y.shape[1])}}
    meta = {"table": "frame_embedding", "method": "continuous-st-isomap", "frames": int(len(Y)),
            "eigenvalues": [float(v) for v in model.eigenvalues_], "residual_variance": float(model.residual_variance_),
            "graph_components": int(model.n_graph_components_), "ctn_pairs": int(len(model.ctn_pairs_)),
            "landmarks": None if model.landmark_indices_ is None else int(len(model.landmark_indices_))}
    arrays = {"eigenvalues": np.asarray(model.eigenvalues_), "ctn_pairs": model.ctn_pairs_}
    if model.landmark_indices_ is not None:
        arrays["landmarks"] = model.landmark_indices_
    if params.store_distances:
        arrays["geodesic" if model.dist_matrix_ is not None else "landmark_distances"] = (
            model.dist_matrix_ if model.dist_matrix_ is not None else model.landmark_distances_)
    return {"embedding": Output(pa.table(cols), meta), "distances": Output(arrays, {"method": "continuous-st-isomap"})}


@stage("build_vocabulary",
       inputs={"motions": "list[motion|synthesis]", "segments": "list[segments]", "embedding": "embedding",
               "groups": "groups"},
       outputs={"primitives": "vocabulary", "exemplars": "vocabulary", "transitions": "vocabulary",
                "meta_levels": "vocabulary", "flowfields": "vocabulary", "report": "report"},
       params=VocabularyParams, version="1")
def build_vocabulary(*, motions: list, segments: list, embedding, groups, params: VocabularyParams,
                     ctx: StageContext) -> dict:
    """Eager evaluation and flowfields per primitive, meta-level behaviours, and the vocabulary tables."""
    from pdbv.derive.report import vocabulary_report
    from pdbv.derive.vocabulary import derive_vocabulary

    emb_meta = ctx.input_metadata["embedding"]
    emb_params = emb_meta.get("parameters", {})
    length = int(emb_params.get("length", 100))
    by_motion = _by_member(ctx, "motions", motions)
    X, clips, starts, ends, dof_names, _ = segment_matrix(
        by_motion, _by_member(ctx, "segments", segments), emb_params.get("dofs", "body"),
        bool(emb_params.get("include_root", False)), length)
    ycols = sorted((c for c in embedding.column_names if c.startswith("y") and c[1:].isdigit()), key=lambda c: int(c[1:]))
    Y = np.column_stack([embedding.column(c).to_numpy() for c in ycols])
    level_cols = sorted((c for c in groups.column_names if c.startswith("level")), key=lambda c: int(c[5:]))
    levels = [groups.column(c).to_numpy() for c in level_cols]
    vocab = derive_vocabulary(X, Y, clips, starts, ends, levels, length, params)
    seg_method = segments[0].column("method")[0].as_py() if segments and segments[0].num_rows else None
    provenance = {"segmentation": seg_method, "embedding_method": emb_meta.get("method"),
                  "n_neighbors": emb_params.get("n_neighbors"), "c_ctn": emb_params.get("c_ctn"),
                  "c_atn": emb_params.get("c_atn"), "c_sap": ctx.input_metadata["groups"].get("parameters", {}).get("c_sap")}
    prim = vocab.primitives
    for key, value in provenance.items():
        prim = prim.append_column(key, pa.array([value] * prim.num_rows))
    base = by_motion[sorted(by_motion)[0]]
    png = vocabulary_report(vocab, length, dof_names, base,
                            f"{prim.num_rows} primitives, {len(levels) - 1} meta level(s) "
                            f"({provenance['segmentation']}, {provenance['embedding_method']})")
    shared = {"dof_names": dof_names, "length": length, "skeleton_clip": sorted(by_motion)[0], **provenance}
    return {
        "primitives": Output(prim, {"table": "primitives", "primitives": prim.num_rows, **shared}),
        "exemplars": Output(vocab.exemplars, {"table": "exemplars"}),
        "transitions": Output(vocab.transitions, {"table": "transitions"}),
        "meta_levels": Output(vocab.meta_levels, {"table": "meta_levels", "levels": len(levels) - 1}),
        # The flowfield model's own parameters go with its table: synthesis and classification
        # rebuild the models from it with the k and support factor that built them.
        "flowfields": Output(vocab.flowfields, {"table": "flowfields", "stride": params.store_stride,
                                                "dof_names": dof_names, "k": params.k,
                                                "support_factor": params.support_factor}),
        "report": Output(png, {"primitives": prim.num_rows}, media_type="image/png"),
    }


# -- synthesize: synthesis, classification -------------------------------------------------

def _only(items: list, what: str):
    from pdbv.derive.errors import DeriveError

    if len(items) != 1:
        raise DeriveError(f"expected one {what} artifact, found {len(items)}: choose with dataset:KIND?name=GLOB")
    return items[0]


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
    validity: float = 0.5
    end_progress: float = 0.95
    seed: int = 0
    speed: str = "local"
    max_jump: float = 0.5
    restart: bool = False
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
    from pdbv.synthesize.synthesis import concatenation_synthesis, forward_model_synthesis

    prim_meta = _only(ctx.input_metadata["primitives"], "primitives")
    prim_t, trans_t, flow_t = (_only(primitives, "primitives"), _only(transitions, "transitions"),
                               _only(flowfields, "flowfields"))
    models, initial, trans = _vocabulary_models(prim_t, trans_t, flow_t,
                                                _only(ctx.input_metadata["flowfields"], "flowfields"))
    if params.method == "forward":
        result = forward_model_synthesis(models, initial, trans, params.frames, params.seed, params.end_progress,
                                         speed=params.speed, max_jump=params.max_jump, restart=params.restart)
    elif params.method == "concatenation":
        result = concatenation_synthesis({p: m.trajectories_ for p, m in models.items()}, initial, trans,
                                         params.frames, params.validity, params.seed)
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

    interval: int = 10
    horizon: int = 10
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
    from pdbv.synthesize.encoding import controller_encoding, trajectory_encoding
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

    match_distance: float | None = None


def _mean_trajectories(flowfields) -> dict:
    from pdbv.derive.vocabulary import trajectories_from_table

    return {p: traj.mean(axis=0) for p, (traj, _) in trajectories_from_table(flowfields).items()}


@stage("compare_vocabularies",
       inputs={"primitives": "list[vocabulary]", "transitions": "list[vocabulary]", "flowfields": "list[vocabulary]",
               "derived_primitives": "vocabulary", "derived_transitions": "vocabulary", "derived_flowfields": "vocabulary"},
       outputs={"comparison": "table"}, params=CompareParams, version="1")
def compare_vocabularies(*, primitives, transitions, flowfields, derived_primitives, derived_transitions,
                         derived_flowfields, params: CompareParams, ctx: StageContext) -> dict:
    """The feedback property: does a vocabulary derived from synthesized motion resemble the
    original? Numbers of primitives, matched primitives (mean trajectories), transitions kept."""
    orig = _mean_trajectories(_only(flowfields, "flowfields"))
    new = _mean_trajectories(derived_flowfields)
    steps = min(min(t.shape[0] for t in orig.values()), min(t.shape[0] for t in new.values()))

    def resample(t):
        idx = np.linspace(0, len(t) - 1, steps)
        return np.stack([np.interp(idx, np.arange(len(t)), t[:, d]) for d in range(t.shape[1])], axis=1)

    o_keys, n_keys = sorted(orig), sorted(new)
    original = np.stack([resample(orig[k]) for k in o_keys])
    derived = np.stack([resample(new[k]) for k in n_keys])
    dist = np.sqrt(((derived[:, None] - original[None]) ** 2).mean(axis=(2, 3)))  # (derived, original) RMS
    if params.match_distance is None:
        own = np.sqrt(((original[:, None] - original[None]) ** 2).mean(axis=(2, 3)))
        np.fill_diagonal(own, np.inf)
        threshold = float(np.median(own.min(axis=1))) if len(original) > 1 else float("inf")
    else:
        threshold = float(params.match_distance)
    nearest = dist.argmin(axis=1)
    matched = dist.min(axis=1) <= threshold
    mapping = {n_keys[i]: o_keys[nearest[i]] for i in range(len(n_keys)) if matched[i]}
    orig_edges = {(r["from_primitive"], r["to_primitive"]) for r in _only(transitions, "transitions").to_pylist()
                  if r["level"] == 1}
    new_edges = [(r["from_primitive"], r["to_primitive"]) for r in derived_transitions.to_pylist() if r["level"] == 1]
    mapped = [(mapping[a], mapping[b]) for a, b in new_edges if a in mapping and b in mapping]
    kept = sum(1 for e in mapped if e in orig_edges)
    row = {
        "original_primitives": len(o_keys), "derived_primitives": len(n_keys),
        "matched_primitives": int(matched.sum()), "original_primitives_covered": len(set(mapping.values())),
        "match_distance": threshold, "median_nearest_distance": float(np.median(dist.min(axis=1))),
        "derived_transitions": len(new_edges), "mappable_transitions": len(mapped),
        "transitions_in_original": kept,
    }
    return {"comparison": Output(pa.Table.from_pylist([row]), {"table": "feedback", **row})}


# -- imitation -----------------------------------------------------------------------------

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

    mode: str = "pinned"
    root_assist: float = 0.0
    sim_rate: float = 240.0
    kd_ratio: float = KD_RATIO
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
        TrackingParams,
        filmstrip_png,
        rollout_mcap,
        rollout_table,
        track,
        tracked_motion,
    )
    from pdbv.synthesize.retarget import retarget_metrics, retarget_to_humanoid

    extra = {}
    if params.retarget and "right_knee" not in motion.skeleton.names:
        source = motion
        labelled = None
        if source.metadata.get("source") == "pdbv capture":  # a derived model: label its limbs first
            from pdbv.capture.model import human_joint_positions

            labelled = human_joint_positions(source)
        motion = retarget_to_humanoid(source, labelled)
        extra = {f"retarget_{k}": v for k, v in retarget_metrics(source, motion, labelled).items()}
    rollout = track(motion, TrackingParams(mode=params.mode, root_assist=params.root_assist, sim_rate=params.sim_rate,
                                           kd_ratio=params.kd_ratio, filmstrip_frames=params.filmstrip_frames))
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


# -- capture -------------------------------------------------------------------------------

@stage("validate_capture_session", inputs={"session": "capture-session"}, outputs={"calibration": "json"},
       version="2")
def validate_capture_session(*, session: bytes, params: None, ctx: StageContext) -> dict:
    """Validate a capture-session MCAP (CRCs, calibrations, image sizes, time stamps, frame
    sets) and extract its calibration: cameras, capture volume, frame times."""
    from pdbv.ingest import read_session

    meta = ctx.input_metadata["session"]
    parsed = read_session(session, source=meta.get("source_path", ctx.input_names["session"]))
    decoded = parsed.check_images()  # broken pixels are refused here, not mid-capture
    volume = parsed.capture_volume
    calibration = {"cameras": [c.to_dict() for c in parsed.cameras.values()],
                   "capture_volume": None if volume is None else volume.tolist(),
                   "frame_times": parsed.frame_times.round(9).tolist(), "gaps": parsed.gaps,
                   "metadata": parsed.metadata}
    return {"calibration": Output(calibration, {**parsed.summary(), "images_decoded": decoded})}


@dataclass
class GridParams:
    """Options of ``carving_lookup_table``.

    Attributes
    ----------
    resolution : int
        Voxels along the longest side of the bounds.
    voxel_size : float
        Metres; when set (> 0) it wins over ``resolution``.
    extent : float
        Without a ``capture_volume`` in the session: a cube of this edge (m) about the
        point nearest every camera's optical axis.
    """

    resolution: int = 128
    voxel_size: float = 0.0
    extent: float = 2.0


def _capture_bounds(calibration: dict, extent: float) -> np.ndarray:
    from pdbv.ingest import Camera

    if calibration.get("capture_volume"):
        return np.asarray(calibration["capture_volume"], dtype=np.float64)
    # The point nearest all optical axes: sum (I - d d^T) (p - c) = 0.
    a, b = np.zeros((3, 3)), np.zeros(3)
    for raw in calibration["cameras"]:
        cam = Camera.from_dict(raw)
        d = cam.rig_from_camera[:3, 2]
        proj = np.eye(3) - np.outer(d, d)
        a += proj
        b += proj @ cam.center
    centre = np.linalg.lstsq(a, b, rcond=None)[0]
    return np.stack([centre - extent / 2, centre + extent / 2])


@stage("carving_lookup_table", inputs={"calibration": "json"}, outputs={"table": "array"}, params=GridParams,
       version="1")
def carving_lookup_table(*, calibration: dict, params: GridParams, ctx: StageContext) -> dict:
    """The voxel grid of the capture volume and every voxel centre's pixel in every camera.

    It depends only on (grid, calibration): the workflow's memo reuses it for every run."""
    from pdbv.capture.carving import VoxelGrid, build_lookup_table
    from pdbv.ingest import Camera

    grid = VoxelGrid.from_bounds(_capture_bounds(calibration, params.extent), params.resolution,
                                 params.voxel_size or None)
    table = build_lookup_table(grid, [Camera.from_dict(c) for c in calibration["cameras"]])
    return {"table": Output(table.to_arrays(), {"digest": table.digest, "voxels": grid.n_voxels,
                                                "shape": list(grid.shape), "voxel_size": grid.voxel_size,
                                                "cameras": len(table.cameras)})}


def _frames_of(ctx: StageContext, n: int) -> tuple[int, int]:
    start, stop = ctx.frames or (0, n)
    return start, min(stop, n)


@stage("extract_silhouettes", inputs={"calibration": "json", "session": "capture-session"},
       outputs={"silhouettes": "array"}, params=SilhouetteParams, version="1")
def extract_silhouettes(*, calibration: dict, session: bytes, params: SilhouetteParams, ctx: StageContext) -> dict:
    """Silhouettes by background subtraction for the task's frames, every camera (bit-packed).

    ``calibration`` (from ingest) carries the session's frame count, by which the workflow
    splits the session into tasks."""
    from pdbv.capture.silhouettes import pack_masks, session_silhouettes
    from pdbv.ingest import read_session

    parsed = read_session(session, source=ctx.input_names["session"])
    start, stop = _frames_of(ctx, parsed.n_frames)
    masks = session_silhouettes(parsed, params, start, stop)
    names = list(parsed.cameras)
    stacked = np.stack([masks[n] for n in names], axis=1)  # (F, C, H, W)
    arrays = {"masks": pack_masks(stacked), "width": np.array(stacked.shape[-1]), "cameras": np.array(names),
              "frames": np.arange(start, stop), "times": parsed.frame_times[start:stop]}
    return {"silhouettes": Output(arrays, {"frames": [start, stop], "cameras": len(names),
                                           "foreground_fraction": round(float(stacked.mean()), 5)})}


@dataclass
class CarveParams:
    """Options of ``carve_volumes``.

    Attributes
    ----------
    min_cameras : int
        T: cameras that must see a voxel inside their silhouette; 0 means every camera
        (T = N, the visual hull), which measured best on the default rig.
    """

    min_cameras: int = 0


@stage("carve_volumes", inputs={"silhouettes": "array", "table": "array"}, outputs={"volumes": "volume-sequence"},
       params=CarveParams, version="2")
def carve_volumes(*, silhouettes: dict, table: dict, params: CarveParams, ctx: StageContext) -> dict:
    """Voxel carving of the task's frames through the lookup table."""
    from pdbv.capture.carving import LookupTable, VolumeSequence, carve
    from pdbv.capture.silhouettes import unpack_masks

    lut = LookupTable.from_arrays(table)
    cams = [str(c) for c in silhouettes["cameras"]]
    if cams != lut.cameras:
        raise ValueError(f"the silhouettes' cameras {cams} are not the lookup table's {lut.cameras}")
    masks = unpack_masks(silhouettes["masks"], int(silhouettes["width"]))
    t = params.min_cameras or len(cams)
    occ = np.stack([carve(list(frame), lut, t) for frame in masks])
    seq = VolumeSequence(lut.grid, occ, silhouettes["frames"], silhouettes["times"], t)
    return {"volumes": Output(seq.to_arrays(), {"frames": [int(seq.frames[0]), int(seq.frames[-1]) + 1],
                                                "min_cameras": t, "mean_voxels": float(occ.sum(axis=(1, 2, 3)).mean())})}


@dataclass
class VolumeReportParams:
    """Options of ``assemble_volumes``.

    Attributes
    ----------
    picture_frame : int
        The frame the pictures show; -1: the middle one.
    """

    picture_frame: int = -1


@stage("assemble_volumes", inputs={"session": "capture-session", "silhouettes": "list[array]",
                                   "volumes": "list[volume-sequence]"},
       outputs={"volumes": "volume-sequence", "silhouettes_report": "report", "volume_report": "report"},
       params=VolumeReportParams, version="1")
def assemble_volumes(*, session: bytes, silhouettes: list, volumes: list, params: VolumeReportParams,
                     ctx: StageContext) -> dict:
    """One session's volume batches as one ``volume-sequence``, with its pictures: one frame's
    silhouettes in every camera and the carved volume from two viewpoints."""
    from pdbv.capture.carving import VolumeSequence, occupied_points
    from pdbv.capture.report import silhouettes_png, volume_png
    from pdbv.capture.silhouettes import unpack_masks
    from pdbv.ingest import read_session

    seq = VolumeSequence.concatenate([VolumeSequence.from_arrays(v) for v in volumes])
    parsed = read_session(session, source=ctx.input_names["session"])
    k = len(seq.frames) // 2 if params.picture_frame < 0 else min(params.picture_frame, len(seq.frames) - 1)
    frame = int(seq.frames[k])
    part = next(s for s in silhouettes if frame in set(s["frames"].tolist()))
    masks = unpack_masks(part["masks"][list(part["frames"]).index(frame)], int(part["width"]))
    names = [str(c) for c in part["cameras"]]
    sil_png = silhouettes_png({n: parsed.image(frame, n) for n in names}, dict(zip(names, masks, strict=True)),
                              f"{ctx.member}: silhouettes of frame {frame}")
    up = {"x": 0, "y": 1, "z": 2}.get(parsed.metadata.get("up_axis", "y"), 1)
    vol_png = volume_png(occupied_points(seq.occupancy[k], seq.grid), f"{ctx.member}: frame {frame}", up_axis=up)
    counts = seq.occupancy.reshape(len(seq.frames), -1).sum(axis=1)
    empty = int((counts == 0).sum())
    meta = {"frames": len(seq.frames), "shape": list(seq.grid.shape), "voxel_size": seq.grid.voxel_size,
            "min_cameras": seq.min_cameras, "mean_voxels": float(counts.mean()), "empty_frames": empty,
            "warnings": [f"{empty} of {len(seq.frames)} frames carve to no voxels (the subject outside some "
                         f"camera's view, or empty silhouettes); later stages skip them"] if empty else []}
    return {"volumes": Output(seq.to_arrays(), meta),
            "silhouettes_report": Output(sil_png, {"frame": frame}, media_type="image/png"),
            "volume_report": Output(vol_png, {"frame": frame}, media_type="image/png")}


@dataclass
class SyntheticSessionParams(SyntheticRig):
    """Options of ``render_capture_session``: the rig (``capture.synthetic.SyntheticRig``)
    and which frames to film.

    Attributes
    ----------
    start, frames, step : int
        The motion's frames ``start``, ``start + step``, ... (``frames`` of them; 0: to the end).
    truth_resolution : int
        Voxels along the longest side of the capture volume for the ground-truth occupancy
        (the default grid of ``carving_lookup_table``).
    """

    start: int = 0
    frames: int = 0
    step: int = 1
    truth_resolution: int = 128


@stage("render_capture_session", inputs={"motion": "motion"},
       outputs={"session": "capture-session", "calibration": "json", "truth_joints": "table",
                "truth_volumes": "volume-sequence"}, params=SyntheticSessionParams, version="1")
def render_capture_session(*, motion, params: SyntheticSessionParams, ctx: StageContext) -> dict:
    """Film a motion with a synthetic multi-camera rig: the capture-session MCAP, its
    calibration (read back from the MCAP, so it is validated), and the ground truth: joint
    positions per frame and occupancy on the default carving grid."""
    from pdbv.capture import VolumeSequence, VoxelGrid, render_session
    from pdbv.capture.body import occupancy
    from pdbv.ingest import read_session, resample

    if params.step < 1 or params.start < 0 or params.start >= motion.n_frames:
        raise ValueError(f"start={params.start}, step={params.step} do not fit a motion of {motion.n_frames} frames")
    stop = motion.n_frames if params.frames <= 0 else min(motion.n_frames, params.start + params.frames * params.step)
    # Decimation by an integer step keeps the source frames themselves.
    clip = resample(motion.with_frames(slice(params.start, stop)), motion.frame_rate / params.step)
    synthetic = render_session(clip, params, subject=ctx.member or "synthetic")
    parsed = read_session(synthetic.mcap, source=f"{ctx.member}.mcap")
    calibration = {"cameras": [c.to_dict() for c in parsed.cameras.values()],
                   "capture_volume": synthetic.capture_volume.tolist(), "frame_times": parsed.frame_times.tolist(),
                   "gaps": parsed.gaps, "metadata": parsed.metadata}
    rows = [{"frame": k, "time": k / clip.frame_rate, "joint": name, "x": float(p[k, 0]), "y": float(p[k, 1]),
             "z": float(p[k, 2])} for name, p in synthetic.joint_positions.items() for k in range(clip.n_frames)]
    grid = VoxelGrid.from_bounds(synthetic.capture_volume, params.truth_resolution)
    occ = np.stack([occupancy(synthetic.body, grid, k) for k in range(clip.n_frames)])
    truth = VolumeSequence(grid, occ, np.arange(clip.n_frames), parsed.frame_times, 0)
    summary = parsed.summary()
    coverage = {"frames_outside_view": len(synthetic.frames_outside), "covering_distance_m": synthetic.covering_distance,
                "warnings": synthetic.warnings}
    return {"session": Output(synthetic.mcap, {**summary, **coverage, "synthetic": True,
                                               "source_motion": ctx.input_names["motion"]}),
            "calibration": Output(calibration, summary),
            "truth_joints": Output(pa.Table.from_pylist(rows), {"table": "truth_joints", "frames": clip.n_frames}),
            "truth_volumes": Output(truth.to_arrays(), {"frames": clip.n_frames, "shape": list(grid.shape),
                                                        "voxel_size": grid.voxel_size, "ground_truth": True})}


# The library's defaults, so the stage and NonlinearSphericalShells cannot drift apart.
_NSS = {k: v.default for k, v in inspect.signature(NonlinearSphericalShells).parameters.items()}


@dataclass
class SkeletonCurveParams:
    """Options of ``skeleton_curves``; see ``capture.nss.NonlinearSphericalShells``.

    Attributes
    ----------
    picture_frame : int
        The frame the picture shows; -1: the middle one.
    """

    neighborhood: str = _NSS["neighborhood"]
    n_neighbors: int = _NSS["n_neighbors"]
    n_shells: int = _NSS["n_shells"]
    landmarks: int = _NSS["landmarks"]
    separation: float = _NSS["separation"]
    min_branch_shells: int = _NSS["min_branch_shells"]
    max_points: int = _NSS["max_points"]
    split_disconnected: bool = _NSS["split_disconnected"]
    picture_frame: int = -1


@stage("skeleton_curves", inputs={"volumes": "volume-sequence"},
       outputs={"curves": "skeleton-curves", "report": "report"}, params=SkeletonCurveParams, version="2")
def skeleton_curves(*, volumes: dict, params: SkeletonCurveParams, ctx: StageContext) -> dict:
    """Nonlinear spherical shells on every frame of a volume sequence: the skeleton curve per
    frame (one row per node), and a picture of one frame's volume, its intrinsic "Da Vinci"
    volume and its skeleton curve."""
    import dataclasses

    from pdbv.capture import VolumeSequence, occupied_points
    from pdbv.capture.nss import NonlinearSphericalShells
    from pdbv.capture.report import skeleton_curve_png

    seq = VolumeSequence.from_arrays(volumes)
    options = {f.name: getattr(params, f.name) for f in dataclasses.fields(params) if f.name != "picture_frame"}
    k_pic = len(seq.frames) // 2 if params.picture_frame < 0 else min(params.picture_frame, len(seq.frames) - 1)
    tables, leaves, png = [], [], b""
    for k, frame in enumerate(seq.frames):
        points = occupied_points(seq.occupancy[k], seq.grid)
        if len(points) < 50:
            leaves.append(0)
            continue
        nss = NonlinearSphericalShells(**options).fit(points)
        curve = nss.curve_
        tables.append(curve.to_table(int(frame), float(seq.times[k])))
        leaves.append(len(curve.leaves))
        if k == k_pic:
            png = skeleton_curve_png(nss.points_, nss.embedding_, curve, f"{ctx.member}: frame {int(frame)}")
    if not tables:
        raise ValueError("no frame of the volume sequence has enough occupied voxels for a skeleton curve")
    table = pa.concat_tables(tables)
    counts = np.bincount(leaves, minlength=6).tolist()
    meta = {"table": "skeleton_curves", "frames": len(seq.frames), "leaves_histogram": counts,
            "median_leaves": float(np.median(leaves))}
    return {"curves": Output(table, meta), "report": Output(png, {"frame": int(seq.frames[k_pic])}, media_type="image/png")}


@dataclass
class ModelMotionParams:
    """Options of ``capture_model_motion``; see ``capture.model``.

    Attributes
    ----------
    bend : float
        Pass 1: a link ends where the skeleton points leave its chord by this fraction of
        the chord's length.
    cutoff : float
        Pass 3: low-pass cut-off of the joint positions, Hz (0: none).
    """

    bend: float = 0.12
    cutoff: float = 6.0


@stage("capture_model_motion", inputs={"volumes": "volume-sequence", "curves": "list[skeleton-curves]"},
       outputs={"motion": "motion"}, params=ModelMotionParams, version="2")
def capture_model_motion(*, volumes: dict, curves: list, params: ModelMotionParams, ctx: StageContext) -> dict:
    """Model and motion capture from the skeleton curves of a sequence (three passes; the
    curves may come in frame batches): a kinematic model derived from the volumes alone and
    its motion, BVH-exportable."""
    from pdbv.capture.model import capture_motion
    from pdbv.capture.nss import SkeletonCurve

    df = pa.concat_tables(curves).to_pandas()
    frames = sorted(df["frame"].unique())
    per_frame = [SkeletonCurve.from_table(df[df["frame"] == f].sort_values("node").to_dict("list")) for f in frames]
    times = np.array([df.loc[df["frame"] == f, "time"].iloc[0] for f in frames])
    rate = float(1.0 / np.median(np.diff(times))) if len(times) > 1 and np.all(np.diff(times) > 0) else 30.0
    motion, model, maps = capture_motion(per_frame, rate, bend=params.bend, cutoff=params.cutoff)
    motion.metadata.update({"source": "pdbv capture", "capture_frames": [int(f) for f in frames]})
    seen = [float(np.mean([mp[m] is not None for mp in maps])) for m in range(len(model.parents))]
    total = len(volumes["frames"])
    meta = {"frames": motion.n_frames, "frame_rate": rate, "joints": motion.skeleton.n_joints,
            "model_branches": len(model.parents), "branch_parents": model.parents,
            "links_per_branch": [len(f) + 1 for f in model.fractions], "branch_seen_fraction": seen,
            "session_frames": total,
            "warnings": [f"the captured motion keeps {motion.n_frames} of the session's {total} frames: the others "
                         "had no skeleton curve (empty volumes)"] if motion.n_frames < total else []}
    return {"motion": Output(motion, meta)}
