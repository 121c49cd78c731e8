"""Imitation metrics: every DeepMimic clip in pybullet_data tracked by the humanoid, pinned and free.

Pinned: the torso follows the reference by a fixed constraint, the joints by stable PD
with reference velocities (DeepMimic's gains). Free: a floating base with a root assist
capped at --assist newtons (0 for none) and fall detection. Real takes from
../shared/data need retargeting to the humanoid first, which this version does not do yet.

    python benchmarks/imitation.py [--assist 300]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from _common import print_table  # noqa: E402

from ingest import deepmimic_clips, read_deepmimic  # noqa: E402
from synthesize.humanoid import TrackingParams, track  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--assist", type=float, default=300.0)
    args = parser.parse_args()
    rows = []
    for name, path in deepmimic_clips().items():
        motion = read_deepmimic(path)
        for mode in ("pinned", "free"):
            m = track(motion, TrackingParams(mode=mode, root_assist=args.assist if mode == "free" else 0.0)).metrics
            rows.append([name, mode, motion.n_frames, f"{m['mean_joint_error_rad']:.3f}", f"{m['max_joint_error_rad']:.2f}",
                         f"{m['mean_end_effector_error_m'] * 100:.1f}", f"{m['root_error_m'] * 100:.1f}",
                         "-" if m["time_to_fall_s"] is None else f"{m['time_to_fall_s']:.2f}",
                         f"{m['mean_assist_force_n']:.0f}", f"{m['real_time_factor']:.0f}x"])
    print_table(f"DeepMimic clips on the pybullet humanoid (free: root assist <= {args.assist:g} N)",
                ["clip", "mode", "frames", "joint err (rad)", "max", "end-effector err (cm)", "root err (cm)",
                 "fell at (s)", "assist (N)", "real time"], rows)


if __name__ == "__main__":
    main()
