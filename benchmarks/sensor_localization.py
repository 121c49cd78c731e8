"""Relative localization of body-worn sensors (seed A.2): pdbv against classical MDS and SMACOF.

Sensors are put on real takes' bodies (joints first, then limb surfaces), their pairwise
readings simulated (per-mote transmit and receive gains, hence asymmetric; reading noise;
dropout), and each frame localized from its readings alone by pdbv (``capture.sensors``:
the seed's symmetrization and significant-symmetry landmarks, Isomap through derive's
Landmark MDS; then each mote's transmit-minus-receive gain calibrated over the take, and a
weighted stress refinement over the pairs read), beside the seed's exact configuration
(each frame alone, no calibration, no refinement), by classical MDS of the readings
averaged with their transposes, and by
scikit-learn's SMACOF (``sklearn.manifold.MDS``, metric, precomputed, from the classical
solution) on the same matrix. Error: mean distance of each sensor to the truth after the
best similarity transform, per frame.

    python benchmarks/sensor_localization.py [--data DIR] [--takes FILE ...] [--json OUT] [--picture OUT.png]

Reported: the goal setting (20 sensors, 2 cm noise, 10% asymmetry), then how the error
grows with noise, dropout and sensor count, in one table and one picture.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_data_and_json_arguments, print_table, write_json  # noqa: E402
from _data import SHARED  # noqa: E402

from pdbv.capture.sensors import (  # noqa: E402
    SensorLocalizationParams,
    SensorReadingParams,
    body_sensor_positions,
    localize,
    localize_sequence,
    procrustes,
    simulate_readings,
)
from pdbv.derive.isomap import classical_mds  # noqa: E402
from pdbv.ingest import canonical_joint_positions, load_bvh  # noqa: E402

SEED = SensorLocalizationParams(impute_iterations=0, refine_iterations=0, calibrate_gains=False)
GOAL = {"sensors": 20, "noise_m": 0.02, "asymmetry": 0.10, "dropout": 0.0}
DEFAULT_TAKES = ("bandai-namco-1/dataset-1_byebye_happy_001.bvh", "bandai-namco-1/dataset-1_walk_normal_001.bvh",
                 "bandai-namco-1/dataset-1_dash_active_001.bvh")


def baseline_matrix(R: np.ndarray) -> np.ndarray:
    """The readings as the baselines take them: each pair's two readings averaged (the one
    heard where the other was lost; the mean of all readings where neither was)."""
    with np.errstate(invalid="ignore"):
        D = np.where(np.isnan(R), R.T, np.where(np.isnan(R.T), R, 0.5 * (R + R.T)))
    D = np.where(np.isnan(D), np.nanmean(D), D)
    np.fill_diagonal(D, 0.0)
    return D


def errors_for(X: np.ndarray, setting: dict, random_state: int) -> dict:
    """Mean error (m) per method and pdbv's ms per frame over the frames of X (T, N, 3)."""
    from sklearn.manifold import MDS

    R = simulate_readings(X, SensorReadingParams(noise_m=setting["noise_m"], asymmetry=setting["asymmetry"],
                                                 dropout=setting["dropout"]), random_state)
    out = {"pdbv": [], "seed": [], "mds": [], "smacof": []}
    t0 = time.perf_counter()
    tracks = localize_sequence(R)
    t_pdbv = time.perf_counter() - t0
    for t in range(len(X)):
        out["pdbv"].append(procrustes(tracks[t], X[t], scale=True)[1])
        # The seed's exact configuration: each frame alone, min(D, D^T), landmark Isomap, as it is.
        out["seed"].append(procrustes(localize(R[t], SEED)[0], X[t], scale=True)[1])
        D = baseline_matrix(R[t])
        Y0 = classical_mds(D, 3)[0]
        out["mds"].append(procrustes(Y0, X[t], scale=True)[1])
        smacof = MDS(n_components=3, metric_mds=True, n_init=1, init="classical_mds", max_iter=300,
                     metric="precomputed", random_state=random_state, normalized_stress="auto")
        Ys = smacof.fit_transform(D)
        out["smacof"].append(procrustes(Ys, X[t], scale=True)[1])
    res = {f"{k}_error_m": float(np.mean(v)) for k, v in out.items()}
    res["ms_per_frame"] = 1000 * t_pdbv / len(X)
    return res


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_data_and_json_arguments(parser, "A folder of BVH files (default: ../shared/data).")
    parser.add_argument("--takes", nargs="+", metavar="FILE", help="Files of DIR to put sensors on.")
    parser.add_argument("--frames", type=int, default=20, help="Frames per take, spread over it.")
    parser.add_argument("--picture", metavar="PNG", help="Also draw the degradation curves here.")
    args = parser.parse_args()
    data = Path(args.data) if args.data else SHARED
    files = [data / f for f in args.takes] if args.takes else [data / f for f in DEFAULT_TAKES if (data / f).exists()]
    if not files:
        files = sorted(data.rglob("*.bvh"))[:3]
    if not files:
        raise SystemExit(f"{data}: no BVH files")
    joints = []
    for f in files:
        motion = load_bvh(f)
        pos = canonical_joint_positions(motion)
        frames = np.linspace(0, motion.n_frames - 1, min(args.frames, motion.n_frames)).astype(int)
        joints.append({k: v[frames] for k, v in pos.items()})
    print(f"{len(files)} takes, {args.frames} frames each: {', '.join(f.name for f in files)}")

    def run(setting: dict) -> dict:
        per = [errors_for(body_sensor_positions(j, setting["sensors"], random_state=k)[0], setting, k)
               for k, j in enumerate(joints)]
        return {key: float(np.mean([p[key] for p in per])) for key in per[0]}

    t_start = time.perf_counter()
    result: dict = {"takes": [str(f) for f in files], "frames_per_take": args.frames,
                    "goal_setting": {**GOAL, **run(GOAL)}}
    sweeps = {"noise_m": [0.0, 0.01, 0.02, 0.04], "dropout": [0.0, 0.1, 0.2, 0.3], "sensors": [10, 20, 40, 60]}
    rows = []
    result["degradation"] = {}
    for key, values in sweeps.items():
        result["degradation"][key] = []
        for value in values:
            r = run({**GOAL, key: value})
            result["degradation"][key].append({key: value, **r})
            rows.append([f"{key}={value}", f"{100 * r['pdbv_error_m']:.2f}", f"{100 * r['seed_error_m']:.2f}",
                         f"{100 * r['mds_error_m']:.2f}", f"{100 * r['smacof_error_m']:.2f}",
                         f"{r['ms_per_frame']:.1f}"])
    g = result["goal_setting"]
    print_table("localization error after similarity alignment (cm), goal setting: 20 sensors, 2 cm noise, "
                "10% asymmetry", ["setting", "pdbv", "seed's configuration", "classical MDS", "SMACOF", "pdbv ms/frame"],
                [["goal", f"{100 * g['pdbv_error_m']:.2f}", f"{100 * g['seed_error_m']:.2f}",
                  f"{100 * g['mds_error_m']:.2f}", f"{100 * g['smacof_error_m']:.2f}", f"{g['ms_per_frame']:.1f}"],
                 *rows])
    print(f"\npdbv / SMACOF error ratio at the goal setting: {g['pdbv_error_m'] / g['smacof_error_m']:.2f}")
    result["seconds"] = time.perf_counter() - t_start
    if args.picture:
        from pdbv.ingest.figures import png_bytes, pyplot

        plt = pyplot()
        fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
        for ax, (key, entries) in zip(axes, result["degradation"].items(), strict=True):
            x = [e[key] for e in entries]
            for method, style in (("pdbv", "o-"), ("seed", "o:"), ("mds", "s--"), ("smacof", "^:")):
                ax.plot(x, [100 * e[f"{method}_error_m"] for e in entries], style, label=method)
            ax.set_xlabel(key)
            ax.set_ylabel("error (cm)")
            ax.axhline(3.0, color="gray", lw=0.8)
        axes[0].legend(fontsize=8)
        fig.suptitle("sensor localization error against noise, dropout and sensor count (goal 3 cm)", fontsize=10)
        Path(args.picture).write_bytes(png_bytes(fig, tight=True))
        print(f"wrote {args.picture}")
    print(f"total {result['seconds']:.1f} s")
    write_json(args.json, result)


if __name__ == "__main__":
    main()
