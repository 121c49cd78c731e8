"""Isomap speed: scikit-learn's Isomap against pdbv's spatial Isomap and segmented ST-Isomap.

Same run, same points: N = 1,000 / 2,000 / 4,000 vectors of dimension 300 from real motion
(8-frame windows of the 42-DOF Bandai Namco joint angles, first 300 of their 336 values),
K = 10 neighbours, 15 components. scikit-learn runs with its defaults (eigen_solver='auto', which
picks a dense solver here) and with 'arpack'; pdbv exact, and with 500 landmarks.

    python benchmarks/isomap.py [--sizes 1000 2000 4000] [--data DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_data_and_json_arguments, print_table, write_json  # noqa: E402
from _data import stream_42dof, use_data  # noqa: E402

from pdbv.derive.isomap import SegmentedSTIsomap, SpatialIsomap  # noqa: E402


def points(n: int) -> tuple[np.ndarray, np.ndarray]:
    """n vectors of 300 values: 8-frame windows (8 x 42 = 336 values, first 300 kept), taken
    every 4th frame of the Bandai stream, and the take each comes from."""
    frames, clips, _ = stream_42dof(n * 5 + 2000)  # room for windows skipped at take ends
    starts = [s for s in range(0, len(frames) - 8, 4) if clips[s] == clips[s + 7]][:n]
    X = np.stack([frames[s:s + 8].reshape(-1)[:300] for s in starts])
    return X, clips[starts]


def timed(estimator, *data) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = estimator.fit(*data)
    return time.perf_counter() - t0, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 2000, 4000])
    add_data_and_json_arguments(parser, "A folder of BVH files (a MANIFEST.tsv lists them, else every *.bvh; "
                                        "default ../shared/data's Bandai Namco takes).")
    args = parser.parse_args()
    use_data(args.data)
    from sklearn.manifold import Isomap

    rows, results = [], []
    for n in args.sizes:
        X, clips = points(n)
        assert X.shape == (n, 300)
        t_sk, sk = timed(Isomap(n_neighbors=10, n_components=15), X)
        t_ska, _ = timed(Isomap(n_neighbors=10, n_components=15, eigen_solver="arpack"), X)
        t_iso, ours = timed(SpatialIsomap(n_neighbors=10, n_components=15), X)
        t_lm, _ = timed(SpatialIsomap(n_neighbors=10, n_components=15, landmarks=500), X)
        t_st, _ = timed(SegmentedSTIsomap(n_neighbors=10, n_components=15, max_neighbors_per_clip=None), X, clips)
        t_stl, _ = timed(SegmentedSTIsomap(n_neighbors=10, n_components=15, landmarks=500, max_neighbors_per_clip=None), X, clips)
        # Same answer as scikit-learn (up to sign and rotation within equal eigenvalues).
        agree = min(abs(np.corrcoef(sk.embedding_[:, k], ours.embedding_[:, k])[0, 1]) for k in range(3))
        results.append({"n": n, "sklearn_default_s": t_sk, "sklearn_arpack_s": t_ska, "isomap_s": t_iso,
                        "landmark_isomap_s": t_lm, "st_isomap_s": t_st, "landmark_st_isomap_s": t_stl,
                        "ratio_sklearn_over_isomap": t_sk / t_iso, "axis_correlation_min": agree})
        rows.append([n, f"{t_sk:.2f}", f"{t_ska:.2f}", f"{t_iso:.2f}", f"{t_lm:.2f}", f"{t_st:.2f}", f"{t_stl:.2f}",
                     f"{t_sk / t_iso:.1f}x", f"{t_sk / t_lm:.1f}x", f"{t_sk / t_stl:.1f}x", f"{agree:.4f}"])
    print_table("Isomap, K=10, 15 components, dimension 300 (seconds; speed-up against sklearn defaults)",
                ["N", "sklearn default", "sklearn arpack", "pdbv isomap", "pdbv L-isomap(500)", "pdbv ST-isomap",
                 "pdbv L-ST-isomap(500)", "exact vs default", "L vs default", "L-ST vs default", "|corr| axes 1-3"],
                rows)
    write_json(args.json, {"sizes": results})


if __name__ == "__main__":
    main()
