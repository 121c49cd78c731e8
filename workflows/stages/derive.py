"""Behaviour vocabularies (seed chapters 3-5): segmentation, embeddings, groups, vocabularies.

Each stage: decode inputs -> one library call -> encode outputs (see :mod:`pdbv.workflows.registry`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from pdbv.derive.errors import DeriveError
from pdbv.derive.evaluation import EvaluationParams
from pdbv.derive.grouping import MetaLevels, PrimitiveGrouping, TransitionCommunities
from pdbv.derive.isomap import ContinuousSTIsomap, SegmentedSTIsomap
from pdbv.derive.segmentation import KinematicCentroidParams, ZFunctionParams
from pdbv.derive.timenorm import balance_posture, clip_features, segment_matrix, take_matrix
from pdbv.derive.vocabulary import VocabularyParams
from pdbv.ingest import (
    canonical_joint_positions,
    feature_view,
    preset_joints,
)

from ..registry import Output, StageContext, library_default, library_kwargs, stage
from ._common import _by_member, _only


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
    lowpass_hz: float | None = library_default(ZFunctionParams, "lowpass_hz")
    threshold_stat: str = library_default(ZFunctionParams, "threshold_stat")
    threshold_factor: float = library_default(ZFunctionParams, "threshold_factor")
    substructures: list = library_default(KinematicCentroidParams, "substructures")
    tau: float = library_default(KinematicCentroidParams, "tau")
    epsilon: int = library_default(KinematicCentroidParams, "epsilon")
    idle_pass: bool = library_default(KinematicCentroidParams, "idle_pass")
    # Both methods take it; the library gives both the same default (a test checks).
    min_length: int = library_default(ZFunctionParams, "min_length")


@stage("segment_motion", inputs={"motion": "motion|synthesis"}, outputs={"segments": "segments"},
       params=SegmentParams, version="1")
def segment_motion(*, motion, params: SegmentParams, ctx: StageContext) -> dict:
    """Segment one clip by z-function or kinematic centroid (clip ends are boundaries)."""
    from pdbv.derive.segmentation import segment_kinematic_centroid, segment_zfunction

    clip = ctx.member or "clip"
    extra = {}
    if params.method == "zfunction":
        joints = preset_joints(motion.skeleton, params.dofs, motion.metadata)
        view = feature_view(motion, joints=joints, include_root=False)
        zp = ZFunctionParams(**library_kwargs(params, ZFunctionParams))
        intervals, z, threshold = segment_zfunction(clip, view.values, motion.frame_rate, zp)
        extra = {"threshold": threshold, "z_mean": float(z.mean())}
    elif params.method == "kinematic-centroid":
        kp = KinematicCentroidParams(**{**library_kwargs(params, KinematicCentroidParams),
                                        "substructures": list(params.substructures), "min_length": params.min_length})
        ee = feature_view(motion).end_effectors if params.idle_pass else None
        intervals = segment_kinematic_centroid(clip, canonical_joint_positions(motion), motion.frame_rate, kp, ee)
    else:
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
    features : str
        What segments are compared by: ``positions`` (joint positions in the body's frame
        and the pelvis's travel) or ``angles`` (joint angles, the seed's). The vocabulary's
        trajectories are joint angles either way.
    dofs : str
        Joint preset of the segment features (``upper-body``, ``body``, ``full``).
    include_root : bool
        With ``angles``: include global position and orientation (the seed's 48 vs 42 DOF).
    length : int
        Time-normalization samples per segment, l (seed: 100).
    balance_posture : bool
        Compare segments as their motion about their mean pose plus that mean pose, each
        weighed by its spread (``derive.timenorm.balance_posture``), instead of sample by
        sample, where the mean pose counts ``length`` times (seed: sample by sample).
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
    max_neighbors_per_clip : int or None
        Isomaps: at most this many of a segment's K neighbours from one take (None, the
        seed's: the K nearest wherever they are).
    stored_neighbors : int
        Nearest segments kept per segment (in the compared features) in the ``distances``
        artifact, as ``neighbors``: what the meta levels' communities link segments by.
    """

    method: str = "st-isomap"
    features: str = library_default(clip_features, "features")
    dofs: str = "body"
    include_root: bool = False
    length: int = 100
    balance_posture: bool = False
    n_neighbors: int = library_default(SegmentedSTIsomap, "n_neighbors")
    c_ctn: float = library_default(SegmentedSTIsomap, "c_ctn")
    c_atn: float = library_default(SegmentedSTIsomap, "c_atn")
    n_components: int = library_default(SegmentedSTIsomap, "n_components")
    components: str = library_default(SegmentedSTIsomap, "components")
    landmarks: int | None = library_default(SegmentedSTIsomap, "landmarks")
    max_neighbors_per_clip: int | None = library_default(SegmentedSTIsomap, "max_neighbors_per_clip")
    stored_neighbors: int = 50


@stage("embed_segments", inputs={"motions": "list[motion|synthesis]", "segments": "list[segments]"},
       outputs={"embedding": "embedding", "distances": "array"}, params=EmbedParams, version="1")
def embed_segments(*, motions: list, segments: list, params: EmbedParams, ctx: StageContext) -> dict:
    """Time-normalize every segment of the dataset (one stream; clips are hard boundaries)
    and embed them with segmented ST-Isomap, spatial Isomap or PCA."""
    from dataclasses import asdict

    from pdbv.derive.isomap import embed, embedding_options, knn

    X, clips, start_col, end_col, dof_names, _ = segment_matrix(
        _by_member(ctx, "motions", motions), _by_member(ctx, "segments", segments), params.dofs,
        params.include_root, params.length, params.features)
    if params.balance_posture:
        X = balance_posture(X, params.length)
    clip_col = clips.tolist()
    options = {**asdict(params), "keep_neighbors": params.stored_neighbors}
    model = embed(params.method, X, clips, **embedding_options(params.method, options))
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
    if params.stored_neighbors > 0 and len(X) > 1:
        m = min(params.stored_neighbors, len(X) - 1)
        kept = getattr(model, "kept_neighbors_", None)  # the Isomaps' own search; PCA has none
        arrays["neighbors"] = (knn(X, m)[0] if kept is None else kept[:, :m]).astype(np.int32)
    return {"embedding": Output(pa.table(cols), meta), "distances": Output(arrays, {"method": params.method})}


@dataclass
class GroupParams:
    """Options of the ``group_segments`` stage (seed 4.3, 4.5).

    Attributes
    ----------
    method : str
        How the primitives are grouped (``derive.grouping.PrimitiveGrouping``):
        ``complete-linkage`` (the default: no group wider than ``max_diameter``) or
        ``sweep-and-prune`` (the seed's).
    max_diameter : float or "auto"
        ``complete-linkage``: the widest a primitive may be, as a fraction of the
        embedding's bounding-box diagonal; ``auto``, the default, the mean distance from a
        segment to its ``diameter_neighbors``-th nearest.
    diameter_neighbors : int
    attach_singletons : bool
        ``complete-linkage``: a segment left alone joins its nearest segment's group when
        that lies within the diameter.
    c_sap : float or "auto"
        ``sweep-and-prune``: the separation as a fraction of the embedding's bounding-box
        diagonal (seed: 0.01); ``auto`` reads it from the data
        (``derive.grouping.choose_sap_scale``): the seed's 0.01 makes every bundled 131_0x
        segment its own primitive and leaves a fixed scale to be tuned per dataset.
    eps : float or None
        ``sweep-and-prune``: an absolute separation instead.
    meta_levels : int
        Meta levels above the primitives (0 for none).
    meta_method : str
        ``communities`` (the default: ``derive.grouping.TransitionCommunities``, primitives
        grouped by how often their segments follow each other or are nearest neighbours)
        or ``st-isomap`` (the seed's iterated ST-Isomap, ``derive.grouping.MetaLevels``).
    meta_neighbors, meta_resolution :
        ``communities``: nearest segments of other primitives each segment links to, and
        the modularity resolution.
    meta_components, meta_c_ctn, meta_c_atn :
        ``st-isomap``. Seed: 5, 30, 500.
    meta_c_sap : float
    meta_landmarks, meta_exact_max :
        ``st-isomap``: Landmark MDS for meta levels of more than ``meta_exact_max`` segments
        (None: exact).
    """

    method: str = library_default(PrimitiveGrouping, "method")
    max_diameter: float | str = library_default(PrimitiveGrouping, "max_diameter")
    diameter_neighbors: int = library_default(PrimitiveGrouping, "diameter_neighbors")
    attach_singletons: bool = library_default(PrimitiveGrouping, "attach_singletons")
    c_sap: float | str = library_default(PrimitiveGrouping, "c_sap")
    eps: float | None = library_default(PrimitiveGrouping, "eps")
    meta_levels: int = library_default(MetaLevels, "n_levels")
    meta_method: str = "communities"
    meta_neighbors: int = library_default(TransitionCommunities, "n_neighbors")
    meta_resolution: float = library_default(TransitionCommunities, "resolution")
    meta_components: int = library_default(MetaLevels, "n_components")
    meta_c_ctn: float = library_default(MetaLevels, "c_ctn")
    meta_c_atn: float = library_default(MetaLevels, "c_atn")
    meta_c_sap: float | str = library_default(MetaLevels, "c_sap")
    meta_landmarks: int | str | None = library_default(MetaLevels, "landmarks")
    meta_exact_max: int = library_default(MetaLevels, "exact_max")

    def __post_init__(self) -> None:
        # Conflicting grouping settings fail when the workflow is loaded, before any task runs.
        PrimitiveGrouping(**library_kwargs(self, PrimitiveGrouping)).check_parameters()


@stage("group_segments", inputs={"embedding": "embedding", "distances": "array"},
       outputs={"groups": "groups", "transitions": "table", "report": "report"}, params=GroupParams, version="2")
def group_segments(*, embedding, distances, params: GroupParams, ctx: StageContext) -> dict:
    """Primitive groups, their transition model, meta levels, and a picture."""
    from pdbv.derive.grouping import transition_model
    from pdbv.derive.report import derivation_report

    Y = _coordinates(embedding)
    clips = np.array(embedding.column("clip").to_pylist())
    grouping = PrimitiveGrouping(**library_kwargs(params, PrimitiveGrouping)).fit(Y)
    labels = grouping.labels_
    model = transition_model(labels, clips)
    levels = [labels]
    level_info = []
    if params.meta_method not in ("communities", "st-isomap"):
        raise DeriveError(f"unknown meta_method {params.meta_method!r} (communities, st-isomap)")
    if params.meta_levels > 0 and labels.max() > 0:
        if params.meta_method == "communities":
            if "neighbors" not in distances:
                raise DeriveError("meta_method 'communities' needs the embedding's stored neighbours "
                                 "(embed_segments with stored_neighbors > 0)")
            meta = TransitionCommunities(n_levels=params.meta_levels,
                                         **library_kwargs(params, TransitionCommunities)).fit(
                labels, clips, np.asarray(distances["neighbors"]))
        else:
            meta = MetaLevels(**library_kwargs(params, MetaLevels)).fit(Y, labels, clips)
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

    meta = {"table": "groups", "primitives": int(labels.max() + 1), "method": params.method,
            "eps": grouping.scale_ if params.method == "sweep-and-prune" else None, "c_sap_used": grouping.c_sap_,
            "diameter_used": grouping.diameter_,
            "levels": level_info,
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
    n_neighbors, n_components, max_neighbors_per_clip, ctn_neighbors, window, eps_tv, c_ctn, c_atn :
        See ``derive.isomap.ContinuousSTIsomap`` (the seed's graph: ``max_neighbors_per_clip``
        and ``ctn_neighbors`` None).
    landmarks : str or int
        ``auto`` or a number of MaxMin landmarks (above ``exact_max`` frames).
    exact_max : int
    store_distances : bool
        Keep the (landmark) geodesic distances in the ``distances`` artifact (M x N floats).
    """

    dofs: str = "upper-body"
    include_root: bool = False
    n_neighbors: int = library_default(ContinuousSTIsomap, "n_neighbors")
    n_components: int = library_default(ContinuousSTIsomap, "n_components")
    max_neighbors_per_clip: int | None = library_default(ContinuousSTIsomap, "max_neighbors_per_clip")
    ctn_neighbors: int | None = library_default(ContinuousSTIsomap, "ctn_neighbors")
    window: int = library_default(ContinuousSTIsomap, "window")
    eps_tv: int = library_default(ContinuousSTIsomap, "eps_tv")
    c_ctn: float = library_default(ContinuousSTIsomap, "c_ctn")
    c_atn: float = library_default(ContinuousSTIsomap, "c_atn")
    landmarks: str | int = library_default(ContinuousSTIsomap, "landmarks")
    exact_max: int = library_default(ContinuousSTIsomap, "exact_max")
    store_distances: bool = False


@stage("embed_frames", inputs={"motions": "list[motion]"}, outputs={"embedding": "embedding", "distances": "array"},
       params=FrameEmbedParams, version="1")
def embed_frames(*, motions: list, params: FrameEmbedParams, ctx: StageContext) -> dict:
    """Embed every frame of the dataset (one stream; clips are hard boundaries) with
    sequentially continuous ST-Isomap and Landmark MDS."""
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
    model = ContinuousSTIsomap(**{**library_kwargs(params, ContinuousSTIsomap), "landmarks": landmarks}).fit(X, clips)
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
    from pdbv.derive.report import REPORT_PRIMITIVES, vocabulary_report
    from pdbv.derive.vocabulary import derive_vocabulary

    emb_meta = ctx.input_metadata["embedding"]
    emb_params = emb_meta.get("parameters", {})
    length = int(emb_params.get("length", 100))
    by_motion = _by_member(ctx, "motions", motions)
    # Joint angles whatever the embedding compared: synthesis and imitation play them back.
    X, clips, starts, ends, dof_names, _ = segment_matrix(
        by_motion, _by_member(ctx, "segments", segments), emb_params.get("dofs", "body"),
        bool(emb_params.get("include_root", False)), length, "angles")
    Y = _coordinates(embedding)
    levels = _levels(groups)
    # Only the models the report draws stay in memory; the tables hold every primitive.
    vocab = derive_vocabulary(X, Y, clips, starts, ends, levels, length, params, keep_models=REPORT_PRIMITIVES)
    seg_method = segments[0].column("method")[0].as_py() if segments and segments[0].num_rows else None
    provenance = {"segmentation": seg_method, "embedding_method": emb_meta.get("method"),
                  "n_neighbors": emb_params.get("n_neighbors"), "c_ctn": emb_params.get("c_ctn"),
                  "c_atn": emb_params.get("c_atn"),
                  "grouping": ctx.input_metadata["groups"].get("method", "sweep-and-prune"),
                  "c_sap": ctx.input_metadata["groups"].get("c_sap_used",
                                                            ctx.input_metadata["groups"].get("parameters", {}).get("c_sap")),
                  "max_diameter": ctx.input_metadata["groups"].get("diameter_used")}
    prim = vocab.primitives
    for key, value in provenance.items():
        prim = prim.append_column(key, pa.array([value] * prim.num_rows))
    base = by_motion[sorted(by_motion)[0]]
    # Levels numbered as `pdbv vocab show` numbers them: the primitives are level 1.
    meta = "; ".join(f"meta level {k}: {len(np.unique(levels[k - 1]))} behaviours" for k in range(2, len(levels) + 1))
    png = vocabulary_report(vocab, length, dof_names, base,
                            f"{prim.num_rows} primitives{'; ' + meta if meta else ''} "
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


def grouping_options(stored: dict) -> dict:
    """``PrimitiveGrouping``'s parameters from a groups artifact's stored ``parameters``
    (those from before the grouping had a choice of method were sweep-and-prune's)."""
    out = {k: stored[k] for k in ("method", "c_sap", "eps", "max_diameter", "diameter_neighbors", "attach_singletons")
           if k in stored}
    out.setdefault("method", "sweep-and-prune")
    return out


@stage("evaluate_vocabulary",
       inputs={"motions": "list[motion]", "segments": "list[segments]", "embedding": "list[embedding]",
               "groups": "list[groups]"},
       outputs={"scores": "table", "folds": "table", "report": "report"}, params=EvaluationParams, version="7")
def evaluate_vocabulary(*, motions: list, segments: list, embedding, groups, params: EvaluationParams,
                        ctx: StageContext) -> dict:
    """Score the vocabulary against the takes' manifest labels: primitive and meta-level
    purity, ARI and cross-style sharing beside PCA and spatial-Isomap baselines at the same
    group count, and classification of takes in unseen groups (leave one style out) beside
    the majority label and 1-NN on PCA of whole takes. Without labels, only segment counts."""
    from pdbv.derive.evaluation import evaluate_vocabulary as evaluate
    from pdbv.derive.evaluation import primitive_deriver
    from pdbv.derive.isomap import embedding_options
    from pdbv.derive.report import evaluation_report

    embedding, groups = _only(embedding, "embedding"), _only(groups, "groups")
    emb = _only(ctx.input_metadata["embedding"], "embedding").get("parameters", {})
    length = int(emb.get("length", 100))
    by_motion = _by_member(ctx, "motions", motions)
    # Embeddings from before segments had a choice of features compared joint angles.
    features, dofs, include_root = emb.get("features", "angles"), emb.get("dofs", "body"), bool(emb.get("include_root"))
    X, clips, starts, ends, _, views = segment_matrix(by_motion, _by_member(ctx, "segments", segments), dofs,
                                                     include_root, length, features)
    if emb.get("balance_posture"):
        X = balance_posture(X, length)  # the rows the vocabulary was derived from
    names = sorted(views)
    # The 1-NN baseline on the other features too: the best baseline is the bar to pass.
    other = "angles" if features == "positions" else "positions"
    other_rows = {other: take_matrix({n: clip_features(by_motion[n], dofs, include_root, other) for n in names},
                                     length)}
    # The same segments in the other features: what classification may decode held-out takes by.
    other_segments = {other: segment_matrix(by_motion, _by_member(ctx, "segments", segments), dofs, include_root,
                                            length, other)[0]}
    index = {n: k for k, n in enumerate(names)}
    meta_by = dict(zip(ctx.input_members["motions"], ctx.input_metadata["motions"], strict=True))
    grouping = grouping_options(_only(ctx.input_metadata["groups"], "groups").get("parameters", {}))
    method = emb.get("method", "st-isomap")
    result = evaluate(X, np.array([index[c] for c in clips]), np.asarray(ends) - np.asarray(starts),
                      _coordinates(embedding), _levels(groups), names,
                      [meta_by[n].get(params.label_column) for n in names],
                      [meta_by[n].get(params.group_column) for n in names], take_matrix(views, length),
                      primitive_deriver(method, grouping, **embedding_options(method, emb)),
                      params, other_rows, other_segments, features, length, grouping["method"],
                      emb.get("max_neighbors_per_clip"))
    folds = pa.Table.from_pylist(result.folds) if result.folds else pa.table({"held_out": pa.array([], pa.string())})
    return {"scores": Output(pa.Table.from_pylist(result.rows), {"table": "evaluation", "summary": result.summary}),
            "folds": Output(folds, {"table": "evaluation_folds"}),
            "report": Output(evaluation_report(result.summary, result.folds), {"takes": len(names)},
                             media_type="image/png")}


def _coordinates(embedding: pa.Table) -> np.ndarray:
    """The (N, d) coordinates of an embedding table (columns y0, y1, ...)."""
    cols = sorted((c for c in embedding.column_names if c.startswith("y") and c[1:].isdigit()), key=lambda c: int(c[1:]))
    return np.column_stack([embedding.column(c).to_numpy() for c in cols])


def _levels(groups: pa.Table) -> list[np.ndarray]:
    """A groups table's labels per level (level1 = primitives, then the meta levels)."""
    cols = sorted((c for c in groups.column_names if c.startswith("level")), key=lambda c: int(c[5:]))
    return [groups.column(c).to_numpy() for c in cols]
