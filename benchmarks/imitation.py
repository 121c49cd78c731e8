"""Imitation metrics: every DeepMimic clip in pybullet_data tracked by the humanoid, pinned and free.

Pinned: the torso follows the reference by a fixed constraint, the joints by stable PD
with reference velocities (DeepMimic's gains). Free: a floating base with a root assist
capped at --assist newtons (0 for none) and fall detection. Then real takes (the bundled
CMU files, Bandai Namco takes from ../shared/data when present), retargeted to the humanoid
first, with the retargeting's own metrics.

    python benchmarks/imitation.py [--assist 300] [--repeats 3] [--data DIR] [--json OUT]

``--data DIR`` retargets and tracks every take in DIR instead of the named real takes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from _common import add_data_and_json_arguments, print_table, write_json  # noqa: E402
from _data import BANDAI, folder_takes, use_data  # noqa: E402

from pdbv.ingest import deepmimic_clips, load_bvh, read_deepmimic  # noqa: E402
from pdbv.ingest.samples import sample_paths  # noqa: E402
from pdbv.synthesize.humanoid import TrackingParams, track  # noqa: E402
from pdbv.synthesize.retarget import retarget_metrics, retarget_to_humanoid  # noqa: E402

REAL = ["dataset-1_walk_normal_001.bvh", "dataset-1_bow_normal_001.bvh", "dataset-1_punch_normal_001.bvh",
        "dataset-1_dance-short_normal_001.bvh"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--assist", type=float, default=300.0)
    parser.add_argument("--repeats", type=int, default=5, help="runs per clip and mode; the best real-time factor is kept")
    add_data_and_json_arguments(parser, "A folder of BVH files (its MANIFEST.tsv, else every *.bvh) to retarget "
                                        "and track instead of the named real takes.")
    args = parser.parse_args()
    rows, records = [], []
    motions = [(name, read_deepmimic(path)) for name, path in deepmimic_clips().items()]
    retarget_rows = []
    if args.data:
        use_data(args.data)
        real = [(label, load_bvh(path)) for label, path, _ in folder_takes()]
    else:
        real = [(p.stem, load_bvh(p)) for p in sample_paths()[:1] + sample_paths()[3:5]]
        real += [(Path(n).stem.replace("dataset-1_", ""), load_bvh(BANDAI / n)) for n in REAL if (BANDAI / n).exists()]
    for name, source in real:
        humanoid = retarget_to_humanoid(source)
        m = retarget_metrics(source, humanoid)
        records.append({"take": name, "retargeting": {k: float(v) for k, v in m.items() if isinstance(v, (int, float))}})
        retarget_rows.append([name, source.metadata.get("skeleton_family"), f"{m['leg_joint_error_mean_m'] * 100:.1f}",
                              f"{m['leg_joint_error_max_m'] * 100:.1f}", f"{m['arm_joint_error_mean_m'] * 100:.1f}",
                              f"{m['foot_height_p5_m']:.3f}/{m['foot_height_p50_m']:.3f}/{m['foot_height_p95_m']:.3f}",
                              f"{m['foot_sliding_m_per_s']:.3f}"])
        motions.append((f"{name} (retargeted)", humanoid))
    track(motions[0][1], TrackingParams())  # warm-up: numpy's first calls cost more than a short clip's loop
    for name, motion in motions:
        for mode in ("pinned", "free"):
            params = TrackingParams(mode=mode, root_assist=args.assist if mode == "free" else 0.0)
            # Timing on this shared 2-core VM varies by 1.5x between identical runs: the
            # real-time factor is the best of --repeats (as timeit takes the minimum).
            runs = [track(motion, params).metrics for _ in range(args.repeats)]
            m = dict(runs[0], real_time_factor=max(r["real_time_factor"] for r in runs))
            records.append({"clip": name, "mode": mode, "frames": motion.n_frames, **{
                k: m[k] for k in ("mean_joint_error_rad", "max_joint_error_rad", "mean_end_effector_error_m",
                                  "root_error_m", "time_to_fall_s", "mean_assist_force_n", "real_time_factor")}})
            rows.append([name, mode, motion.n_frames, f"{m['mean_joint_error_rad']:.3f}", f"{m['max_joint_error_rad']:.2f}",
                         f"{m['mean_end_effector_error_m'] * 100:.1f}", f"{m['root_error_m'] * 100:.1f}",
                         "-" if m["time_to_fall_s"] is None else f"{m['time_to_fall_s']:.2f}",
                         f"{m['mean_assist_force_n']:.0f}", f"{m['real_time_factor']:.0f}x"])
    print_table(f"DeepMimic clips on the pybullet humanoid (free: root assist <= {args.assist:g} N)",
                ["clip", "mode", "frames", "joint err (rad)", "max", "end-effector err (cm)", "root err (cm)",
                 "fell at (s)", "assist (N)", "real time"], rows)
    print_table("retargeting to the humanoid", ["take", "skeleton", "leg err mean (cm)", "leg err max (cm)",
                                                "arm err mean (cm)", "ankle height p5/p50/p95 (m)", "foot sliding (m/s)"],
                retarget_rows)
    write_json(args.json, {"assist_n": args.assist, "results": records})


if __name__ == "__main__":
    main()
