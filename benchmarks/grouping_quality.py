"""Grouping quality on real takes: do the derived primitives separate the activities?

Streams built from ../shared/data/bandai-namco-1 (takes laid end to end; take ends are hard
segment boundaries):

- ``gestures``: bow, bye, byebye, guide across the 15 styles (arm movements; 42 DOF);
- ``locomotion``: walk, walk-back, walk-left, walk-right, run, dash (body, 54 DOF).

For each segmentation method (z-function, kinematic centroid) and each embedding
(segmented ST-Isomap, PCA, spatial Isomap), in one run: segment counts and lengths (the
seed's Table 5.2), the number of primitives (Table 5.3), the weighted purity of primitives
against the activity labels, the adjusted Rand index of the meta-level groups against the
labels, and run times. Groups are compared twice: at the seed's c_sap = 0.01, and at a
matched number of groups (the separation that gives each embedding the same count as
ST-Isomap), since purity rises trivially with the number of groups.

    python benchmarks/grouping_quality.py [--streams gestures locomotion] [--data DIR] [--json OUT]
    python benchmarks/grouping_quality.py --data DIR --labels walk run jump   # one stream of these labels

The joints are found by canonical name, so any known skeleton works; a ``--labels`` stream
uses the body's joints and kinematic-centroid passes over the four limbs. The product's
own evaluation of the same questions, with baselines at matched counts and the defaults
beside the seed's configuration, is ``vocabulary_quality.py``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_data_and_json_arguments, print_table, write_json  # noqa: E402
from _data import bandai_takes, canonical_joints, load_features, use_data  # noqa: E402

from pdbv.derive.grouping import (  # noqa: E402
    MetaLevels,
    adjusted_rand_index,
    sap_epsilon,
    sweep_and_prune,
    weighted_purity,
)
from pdbv.derive.isomap import PCAEmbedding, SegmentedSTIsomap, SpatialIsomap  # noqa: E402
from pdbv.derive.segmentation import (  # noqa: E402
    KinematicCentroidParams,
    ZFunctionParams,
    segment_kinematic_centroid,
    segment_zfunction,
)
from pdbv.derive.timenorm import time_normalize  # noqa: E402
from pdbv.ingest import canonical_joint_positions, feature_view  # noqa: E402

STREAMS = {
    "gestures": (["bow", "bye", "byebye", "guide"], None, ["right_arm", "left_arm"]),
    "locomotion": (["walk", "walk-back", "walk-left", "walk-right", "run", "dash"], "body", ["legs"]),
}
# The body without toes or the pelvis's own rotation, by canonical name (Bandai Namco: Spine ...
# Hand_R, UpperLeg/LowerLeg/Foot _L and _R).
BODY_NO_TOES = ("spine", "chest", "neck", "head",
                *(f"{side}_{j}" for side in ("left", "right") for j in ("collar", "shoulder", "elbow", "wrist")),
                *(f"{side}_{j}" for side in ("left", "right") for j in ("hip", "knee", "ankle")))


def segment_stream(takes, joints, substructures, method):
    rows, clips, labels, lengths = [], [], [], []
    t0 = time.perf_counter()
    for k, row in enumerate(takes):
        motion, view = load_features(row)  # the 42 DOF
        if joints == "body":
            view = feature_view(motion, joints=canonical_joints(motion, BODY_NO_TOES), include_root=False)
        name = Path(row["path"]).stem
        if method == "zfunction":
            intervals, _, _ = segment_zfunction(name, view.values, motion.frame_rate, ZFunctionParams(min_length=5))
        else:
            intervals = segment_kinematic_centroid(name, canonical_joint_positions(motion), motion.frame_rate,
                                                   KinematicCentroidParams(substructures=substructures, tau=0.1,
                                                                           epsilon=5, min_length=5))
        matrix, _ = time_normalize(view.values, intervals, 100)
        rows.append(matrix)
        clips += [k] * len(intervals)
        labels += [row["label"]] * len(intervals)
        lengths += [iv.length for iv in intervals]
    return np.vstack(rows), np.array(clips), np.array(labels), np.array(lengths), time.perf_counter() - t0


def groups_at(Y, n_target):
    """The sweep-and-prune labels whose group count is nearest ``n_target`` (bisection on c_sap)."""
    lo, hi = 1e-4, 1.0
    best = sweep_and_prune(Y, sap_epsilon(Y, 0.01))
    for _ in range(30):
        mid = np.sqrt(lo * hi)
        labels = sweep_and_prune(Y, sap_epsilon(Y, mid))
        if abs(labels.max() + 1 - n_target) < abs(best.max() + 1 - n_target):
            best = labels
        if labels.max() + 1 > n_target:
            lo = mid
        else:
            hi = mid
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--streams", nargs="+", default=list(STREAMS), choices=list(STREAMS))
    parser.add_argument("--labels", nargs="+", help="Instead of --streams: one stream of the takes with these labels.")
    add_data_and_json_arguments(parser, "A folder of BVH files with a MANIFEST.tsv (label; default ../shared/data's "
                                        "Bandai Namco takes).")
    args = parser.parse_args()
    use_data(args.data)
    streams = {"labels": (args.labels, "body", ["right_arm", "left_arm", "right_leg", "left_leg"])} if args.labels \
        else {name: STREAMS[name] for name in args.streams}
    seg_rows, group_rows, records = [], [], []
    for stream, (activities, joints, substructures) in streams.items():
        takes = bandai_takes(activities)
        for method in ("zfunction", "kinematic-centroid"):
            X, clips, truth, lengths, t_seg = segment_stream(takes, joints, substructures, method)
            seg_rows.append([stream, method, len(takes), len(X), f"{lengths.mean():.1f}", int(np.median(lengths)),
                             int(lengths.min()), int(lengths.max()), f"{t_seg:.1f}"])
            target = None
            for name, est in (("ST-Isomap", SegmentedSTIsomap(n_neighbors=5, c_ctn=10, c_atn=1, max_neighbors_per_clip=None)),
                              ("PCA", PCAEmbedding(15)), ("spatial Isomap", SpatialIsomap(n_neighbors=5))):
                t0 = time.perf_counter()
                Y = est.fit(X, clips).embedding_
                seed_labels = sweep_and_prune(Y, sap_epsilon(Y, 0.01))
                target = target or int(max(len(activities) * 4, min(seed_labels.max() + 1, 60)))
                labels = groups_at(Y, target)
                meta = MetaLevels(n_levels=3).fit(Y, labels, clips)
                top = meta.levels_[-1].labels if meta.levels_ else labels
                seconds = time.perf_counter() - t0
                records.append({"stream": stream, "segmentation": method, "embedding": name, "takes": len(takes),
                                "segments": int(len(X)), "groups_seed_c_sap": int(seed_labels.max() + 1),
                                "purity_seed_c_sap": weighted_purity(seed_labels, truth),
                                "groups_matched": int(labels.max() + 1), "purity_matched": weighted_purity(labels, truth),
                                "meta_groups": int(top.max() + 1), "meta_ari": adjusted_rand_index(top, truth),
                                "seconds": seconds})
                group_rows.append([
                    stream, method, name, seed_labels.max() + 1,
                    f"{weighted_purity(seed_labels, truth):.3f}", labels.max() + 1,
                    f"{weighted_purity(labels, truth):.3f}", top.max() + 1,
                    f"{adjusted_rand_index(top, truth):.3f}", getattr(est, "n_graph_components_", 1),
                    f"{seconds:.1f}"])
    print_table("segmentation (seed Table 5.2): segments and their lengths in frames (30 fps)",
                ["stream", "method", "takes", "segments", "mean", "median", "min", "max", "s"], seg_rows)
    print_table("grouping: primitives (seed c_sap=0.01, then matched count), purity vs activity, meta-level ARI",
                ["stream", "segmentation", "embedding", "groups@0.01", "purity@0.01", "groups", "purity",
                 "meta groups", "meta ARI", "graph comps", "s"], group_rows)
    write_json(args.json, {"groups": records})


if __name__ == "__main__":
    main()
