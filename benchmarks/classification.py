"""Classification and imitation through a vocabulary, on held-out real takes.

A vocabulary is derived (kinematic-centroid segments, segmented ST-Isomap, sweep-and-prune,
meta levels, eager evaluation) from the Bandai Namco takes of bow, bye, byebye and guide in
12 of the 15 styles; the takes of the other 3 styles are classified by trajectory encoding
(seed 6.2.1: decision interval and horizon 10 frames, hands as the match). Reported: per
activity, the share of held-out takes whose majority meta-level behaviour maps to their own
activity (a behaviour maps to the activity most of its training exemplars came from), and
the encoding's end-effector error in cm. Then the seed's novel-motion case: a take of an
activity the vocabulary never saw (punch), encoded the same way, with a picture.

    python benchmarks/classification.py [--held-out happy sad old] [--data DIR] [--json OUT]

On another folder (``--data``, with a MANIFEST.tsv of ``label`` and ``style``), name its
``--activities``, ``--held-out`` styles and ``--novel`` label. The product's own
classification, beside scikit-learn's 1-NN, is ``vocabulary_quality.py``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_data_and_json_arguments, print_table, write_json  # noqa: E402
from _data import bandai_takes, load_features, use_data  # noqa: E402

from pdbv.derive.grouping import MetaLevels, sap_epsilon, sweep_and_prune  # noqa: E402
from pdbv.derive.isomap import SegmentedSTIsomap  # noqa: E402
from pdbv.derive.segmentation import KinematicCentroidParams, segment_kinematic_centroid  # noqa: E402
from pdbv.derive.timenorm import time_normalize  # noqa: E402
from pdbv.derive.vocabulary import VocabularyParams, derive_vocabulary  # noqa: E402
from pdbv.ingest import canonical_joint_positions, features_to_motion  # noqa: E402
from pdbv.ingest.features import end_effector_indices  # noqa: E402
from pdbv.synthesize.encoding import controller_encoding, trajectory_encoding  # noqa: E402
from pdbv.synthesize.report import end_effector_report  # noqa: E402

ACTIVITIES = ["bow", "bye", "byebye", "guide"]
LENGTH = 100


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--activities", nargs="+", default=ACTIVITIES)
    parser.add_argument("--held-out", nargs="+", default=["happy", "sad", "old"])
    parser.add_argument("--novel", default="punch")
    parser.add_argument("--support-factor", type=float, default=3.0,
                        help="Flowfield support radius in point spacings (a larger support predicts more intervals)")
    add_data_and_json_arguments(parser, "A folder of BVH files with a MANIFEST.tsv (label, style; default "
                                        "../shared/data's Bandai Namco takes).")
    args = parser.parse_args()
    use_data(args.data)
    activities = list(args.activities)
    t0 = time.perf_counter()
    takes = bandai_takes(activities)
    train = [r for r in takes if r["style"] not in args.held_out]
    test = [r for r in takes if r["style"] in args.held_out]
    rows, clips, labels, starts, ends = [], [], [], [], []
    base = None
    for k, row in enumerate(train):
        motion, view = load_features(row)
        base = base or motion
        ivs = segment_kinematic_centroid(row["path"], canonical_joint_positions(motion), motion.frame_rate,
                                         KinematicCentroidParams(tau=0.1, epsilon=5, min_length=5))
        rows.append(time_normalize(view.values, ivs, LENGTH)[0])
        clips += [k] * len(ivs)
        labels += [row["label"]] * len(ivs)
        starts += [iv.start for iv in ivs]
        ends += [iv.end for iv in ivs]
    X, clips, labels = np.vstack(rows), np.array(clips), np.array(labels)
    Y = SegmentedSTIsomap(n_neighbors=5, c_ctn=10, c_atn=1, max_neighbors_per_clip=None).fit_transform(X, clips)
    prim = sweep_and_prune(Y, sap_epsilon(Y, 0.01))
    meta = MetaLevels(n_levels=3).fit(Y, prim, clips)
    top = meta.levels_[-1].labels if meta.levels_ else prim
    vocab = derive_vocabulary(X, Y, clips, starts, ends, [prim, *[lv.labels for lv in meta.levels_]], LENGTH,
                              VocabularyParams(n_samples=20, support_factor=args.support_factor))
    t_derive = time.perf_counter() - t0
    behaviour_of = {int(p): int(top[prim == p][0]) for p in np.unique(prim)}
    activity_of = {b: Counter(labels[top == b]).most_common(1)[0][0] for b in np.unique(top)}
    dof_names = load_features(train[0])[1].dof_names
    idx, names = end_effector_indices(base)
    hands = [i for i, n in zip(idx, names, strict=True) if n.endswith("wrist")]

    def positions(postures):
        return features_to_motion(postures, dof_names, base).joint_positions()[:, hands]

    results = {a: [] for a in activities}
    errors = {a: [] for a in activities}
    unknown = []
    t1 = time.perf_counter()
    for row in test:
        motion, view = load_features(row)
        enc = trajectory_encoding(view.values, vocab.models, 10, 10, positions)
        known = [lab for lab in enc.labels if lab >= 0]
        unknown.append(1 - len(known) / max(len(enc.labels), 1))
        guess = Counter(activity_of[behaviour_of[int(lab)]] for lab in known).most_common(1)[0][0] if known else None
        results[row["label"]].append(guess == row["label"])
        predicted = np.zeros(len(view.values), dtype=bool)  # frames an interval's winner predicted
        for s, lab in zip(enc.starts, enc.labels, strict=True):
            if lab >= 0:
                predicted[s + 1:s + 11] = True
        diff = np.linalg.norm(positions(enc.encoded) - positions(view.values), axis=-1)
        errors[row["label"]].append(float(diff[predicted].mean()) * 100 if predicted.any() else float("nan"))
    t_classify = time.perf_counter() - t1
    table = [[a, len(results[a]), f"{np.mean(results[a]):.2f}", f"{np.nanmean(errors[a]):.2f}"] for a in activities]
    print(f"vocabulary: {len(train)} takes ({len({r['style'] for r in train})} styles) -> {len(X)} segments -> {prim.max() + 1} primitives, "
          f"{top.max() + 1} top-level behaviours ({t_derive:.1f} s); {len(test)} held-out takes classified in "
          f"{t_classify:.1f} s; intervals no primitive could predict: {np.mean(unknown):.0%}")
    print(f"behaviour -> activity: {dict(sorted(Counter(activity_of.values()).items()))} behaviours per activity")
    print_table("held-out takes (styles " + ", ".join(args.held_out) + ")",
                ["activity", "takes", "accuracy", "end-effector error on predicted frames (cm)"], table)
    print(f"chance (always the most frequent activity): {max(Counter(labels).values()) / len(labels):.2f} of segments")
    novel = bandai_takes([args.novel])[0]
    motion, view = load_features(novel)
    enc = trajectory_encoding(view.values, vocab.models, 10, 10, positions)
    err = float(np.mean(np.linalg.norm(positions(enc.encoded) - positions(view.values), axis=-1))) * 100
    per_frame = np.full(len(view.values), -1)
    for s, lab in zip(enc.starts, enc.labels, strict=True):
        per_frame[s:s + 10] = lab
    out = Path(__file__).resolve().parent / "out"
    out.mkdir(exist_ok=True)
    png = end_effector_report(np.arange(len(per_frame)) / motion.frame_rate, positions(enc.encoded), ["left_wrist",
                              "right_wrist"], per_frame, f"novel motion ({novel['path']}): end-effector error {err:.1f} cm",
                              reference=positions(view.values))
    (out / "novel_motion.png").write_bytes(png)
    print(f"novel motion {novel['path']}: controller {controller_encoding(enc.labels)}; end-effector error {err:.2f} cm; "
          f"{np.mean(enc.labels < 0):.0%} of intervals unpredicted; picture {out / 'novel_motion.png'}")
    write_json(args.json, {
        "train_takes": len(train), "test_takes": len(test), "segments": int(len(X)), "primitives": int(prim.max() + 1),
        "behaviours": int(top.max() + 1), "unpredicted_share": float(np.mean(unknown)),
        "accuracy": {a: float(np.mean(results[a])) if results[a] else None for a in activities},
        "end_effector_error_cm": {a: float(np.nanmean(errors[a])) if errors[a] else None for a in activities},
        "novel": {"take": novel["path"], "end_effector_error_cm": err, "unpredicted_share": float(np.mean(enc.labels < 0))},
        "seconds": {"derive": t_derive, "classify": t_classify}})


if __name__ == "__main__":
    main()
