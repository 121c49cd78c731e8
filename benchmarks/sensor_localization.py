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

    python benchmarks/sensor_localization.py [--data DIR] [--takes FILE ...] [--long FRAMES]
                                             [--json OUT] [--picture OUT.png]

Reported: the goal setting (20 sensors, 2 cm noise, 10% asymmetry), then how the error
grows with noise, dropout and sensor count, in one table and one picture; pdbv's time is
split into the calibration (once per take) and the frames. Then a long session (``--long``
frames, default 10,000: the first take played back and forth) goes through the
``capture-sensors`` workflow as dask tasks on a local cluster, from ingest to the motion,
beside SMACOF's time per frame on the same readings (on 300 of them, single process).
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
    alignment_errors,
    body_sensor_positions,
    calibrate_sensors,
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
    out = {"pdbv": [], "pdbv_ratios_only": [], "seed": [], "mds": [], "smacof": []}
    t0 = time.perf_counter()
    calibration = calibrate_sensors(R)
    t_calibration = time.perf_counter() - t0
    t0 = time.perf_counter()
    tracks = localize_sequence(R, calibration=calibration)
    t_pdbv = time.perf_counter() - t0
    out["pdbv"] = alignment_errors(tracks, X).tolist()
    # What fitting each mote's gain sum with the geometry adds: the ratios' calibration alone.
    ratios_only = localize_sequence(R, SensorLocalizationParams(calibrate_scales=False))
    out["pdbv_ratios_only"] = alignment_errors(ratios_only, X).tolist()
    for t in range(len(X)):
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
    res["calibration_s"] = t_calibration
    return res


def smacof_ms_per_frame(R: np.ndarray, frames: int = 300) -> float:
    """The peer's time per frame (``sklearn.manifold.MDS`` as above) on up to ``frames`` of R."""
    from sklearn.manifold import MDS

    pick = np.linspace(0, len(R) - 1, min(frames, len(R))).astype(int)
    t0 = time.perf_counter()
    for t in pick:
        MDS(n_components=3, metric_mds=True, n_init=1, init="classical_mds", max_iter=300, metric="precomputed",
            random_state=0, normalized_stress="auto").fit_transform(baseline_matrix(R[t]))
    return 1000 * (time.perf_counter() - t0) / len(pick)


def long_session(joints: dict, n_frames: int, frame_rate: float, workers: int | None) -> dict:
    """``n_frames`` of the take played back and forth, 20 motes at the goal setting, through
    the capture-sensors workflow on a local dask cluster: seconds from the ingested session
    to the motion (the cluster's start not counted), and SMACOF's time per frame beside."""
    import tempfile

    from pdbv.catalog import Catalog
    from pdbv.ingest import SensorSession, write_sensor_session
    from pdbv.workflows.ingest import ingest_paths
    from pdbv.workflows.runner import connect, disconnect, run_workflow
    from pdbv.workflows.spec import load_workflow

    k = len(next(iter(joints.values())))
    cycle = np.arange(n_frames) % max(1, 2 * k - 2)
    frames = np.where(cycle < k, cycle, 2 * k - 2 - cycle)
    X, names = body_sensor_positions({j: v[frames] for j, v in joints.items()}, GOAL["sensors"])
    R = simulate_readings(X, SensorReadingParams(noise_m=GOAL["noise_m"], asymmetry=GOAL["asymmetry"]), 0)
    with tempfile.TemporaryDirectory(prefix="pdbv-sensors-") as tmp:
        path = Path(tmp) / "long.sensors.parquet"
        write_sensor_session(SensorSession(R, names, frame_rate, X), path)
        cat = Catalog(Path(tmp) / "catalog", create=True)
        client = connect(None, workers)
        try:
            report = ingest_paths(cat, [path], "bench", client=client)
            if report.failed:
                raise SystemExit("ingest failed: " + "; ".join(e for _, e in report.failed[:3]))
            t0 = time.perf_counter()
            run = run_workflow(cat, load_workflow("capture-sensors"), "bench", client=client)
            seconds = time.perf_counter() - t0
        finally:
            disconnect(client)
        tracks = next(s for s in run.slots if s.stage == "tracks").outputs["table"].artifact.metadata
        tasks = sum(1 for s in run.slots if s.stage == "localized")
    peer = smacof_ms_per_frame(R)
    return {"frames": n_frames, "sensors": GOAL["sensors"], "seconds": seconds, "localize_tasks": tasks,
            "error_m": tracks["error_m"], "mean_residual_m": tracks["mean_residual_m"],
            "smacof_ms_per_frame": peer, "smacof_seconds_one_process": peer * n_frames / 1000}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_data_and_json_arguments(parser, "A folder of BVH files (default: ../shared/data).")
    parser.add_argument("--takes", nargs="+", metavar="FILE", help="Files of DIR to put sensors on.")
    parser.add_argument("--frames", type=int, default=20, help="Frames per take, spread over it.")
    parser.add_argument("--picture", metavar="PNG", help="Also draw the degradation curves here.")
    parser.add_argument("--long", type=int, default=10_000, metavar="FRAMES",
                        help="Frames of the long session run as dask tasks (0: skip it).")
    parser.add_argument("--workers", type=int, default=None, help="Local dask workers (default: one per core).")
    args = parser.parse_args()
    data = Path(args.data) if args.data else SHARED
    files = [data / f for f in args.takes] if args.takes else [data / f for f in DEFAULT_TAKES if (data / f).exists()]
    if not files:
        files = sorted(data.rglob("*.bvh"))[:3]
    if not files:
        raise SystemExit(f"{data}: no BVH files")
    joints = []
    first = None
    for f in files:
        motion = load_bvh(f)
        pos = canonical_joint_positions(motion)
        first = first or (pos, motion.frame_rate)
        frames = np.linspace(0, motion.n_frames - 1, min(args.frames, motion.n_frames)).astype(int)
        joints.append({k: v[frames] for k, v in pos.items()})
    print(f"{len(files)} takes, {args.frames} frames each: {', '.join(f.name for f in files)}")

    def row(label: str, r: dict) -> list[str]:
        return [label, *(f"{100 * r[f'{m}_error_m']:.2f}" for m in ("pdbv", "pdbv_ratios_only", "seed", "mds",
                                                                     "smacof")),
                f"{r['ms_per_frame']:.1f}", f"{r['calibration_s']:.2f}"]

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
            rows.append(row(f"{key}={value}", r))
    g = result["goal_setting"]
    print_table("localization error after similarity alignment (cm), goal setting: 20 sensors, 2 cm noise, "
                "10% asymmetry", ["setting", "pdbv", "pdbv, ratios only", "seed's configuration", "classical MDS",
                                  "SMACOF", "pdbv ms/frame", "pdbv calibration s"],
                [row("goal", g), *rows])
    print(f"\npdbv / SMACOF error ratio at the goal setting: {g['pdbv_error_m'] / g['smacof_error_m']:.2f}")
    if args.long > 0:
        long = result["long_session"] = long_session(first[0], args.long, first[1], args.workers)
        print(f"\n{long['frames']} frames of {long['sensors']} motes through the capture-sensors workflow "
              f"({long['localize_tasks']} localization tasks): {long['seconds']:.1f} s, error "
              f"{100 * long['error_m']:.2f} cm; SMACOF {long['smacof_ms_per_frame']:.1f} ms a frame, "
              f"{long['smacof_seconds_one_process']:.0f} s for the session in one process "
              f"(ratio {long['smacof_seconds_one_process'] / long['seconds']:.1f})")
    result["seconds"] = time.perf_counter() - t_start
    if args.picture:
        from pdbv.ingest.figures import png_bytes, pyplot

        plt = pyplot()
        fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
        for ax, (key, entries) in zip(axes, result["degradation"].items(), strict=True):
            x = [e[key] for e in entries]
            for method, style, label in (("pdbv", "o-", "pdbv"), ("pdbv_ratios_only", "o--", "pdbv, ratios only"),
                                         ("seed", "o:", "seed's configuration"), ("mds", "s--", "classical MDS"),
                                         ("smacof", "^:", "SMACOF (scikit-learn)")):
                ax.plot(x, [100 * e[f"{method}_error_m"] for e in entries], style, label=label)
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
