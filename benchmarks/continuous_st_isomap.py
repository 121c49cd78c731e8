"""Sequentially continuous ST-Isomap at the seed's largest input size.

The seed's Input Motion 1 had 22,549 frames of 42 DOF (5.2.1). This runs the continuous
variant on the first 22,549 frames of the Bandai Namco takes laid end to end (42 DOF, take
ends are hard boundaries; ``--data DIR`` for any folder of BVH files) with Landmark MDS, and
prints its time; run it under ``/usr/bin/time -v`` for the peak memory. The peer, in the same
run: scikit-learn's ``Isomap`` (K = 5, 15 components) on the first ``--peer-frames`` frames of
the same stream, beside ours on those frames (all-pairs shortest paths are out of its reach
at 22,549: 4 GB of distances and hours of Dijkstra here).

    /usr/bin/time -v python benchmarks/continuous_st_isomap.py [--frames 22549] [--landmarks auto] [--json OUT]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_data_and_json_arguments, write_json  # noqa: E402
from _data import stream_42dof, use_data  # noqa: E402

from pdbv.derive.isomap import ContinuousSTIsomap  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=22549)
    parser.add_argument("--landmarks", default="auto")
    parser.add_argument("--window", type=int, default=5)
    parser.add_argument("--peer-frames", type=int, default=4000,
                        help="Frames scikit-learn's Isomap and ours both embed (0: no peer).")
    add_data_and_json_arguments(parser, "A folder of BVH files (a MANIFEST.tsv lists them, else every *.bvh; "
                                        "default ../shared/data's Bandai Namco takes).")
    args = parser.parse_args()
    use_data(args.data)
    t0 = time.perf_counter()
    X, clips, names = stream_42dof(args.frames)
    t_load = time.perf_counter() - t0
    landmarks = args.landmarks if args.landmarks == "auto" else int(args.landmarks)
    model = ContinuousSTIsomap(n_neighbors=5, n_components=15, window=args.window, eps_tv=15, c_ctn=10, c_atn=1,
                               max_neighbors_per_clip=None, ctn_neighbors=None,
                               landmarks=landmarks, exact_max=3000)
    t1 = time.perf_counter()
    model.fit(X, clips)
    t_fit = time.perf_counter() - t1
    Y = model.embedding_
    n_landmarks = 0 if model.landmark_indices_ is None else len(model.landmark_indices_)  # exact below exact_max
    print(f"stream: {X.shape[0]} frames x {X.shape[1]} DOF from {len(names)} takes (loaded in {t_load:.1f} s)")
    print(f"fit: {t_fit:.1f} s; landmarks {n_landmarks}; CTN (KNTN) pairs {len(model.ctn_pairs_)}; "
          f"graph components {model.n_graph_components_}; residual variance {model.residual_variance_:.3f}; "
          f"finite: {bool(np.isfinite(Y).all())}")
    result = {"frames": int(X.shape[0]), "dof": int(X.shape[1]), "takes": len(names), "fit_seconds": t_fit,
              "landmarks": n_landmarks, "ctn_pairs": int(len(model.ctn_pairs_)),
              "graph_components": int(model.n_graph_components_), "residual_variance": float(model.residual_variance_)}
    n = min(args.peer_frames, len(X))
    if n > 0:
        from sklearn.manifold import Isomap

        ours = ContinuousSTIsomap(n_neighbors=5, n_components=15, window=args.window, eps_tv=15, c_ctn=10, c_atn=1,
                                  max_neighbors_per_clip=None, ctn_neighbors=None, landmarks=landmarks, exact_max=3000)
        t2 = time.perf_counter()
        ours.fit(X[:n], clips[:n])
        t_ours = time.perf_counter() - t2
        t3 = time.perf_counter()
        Isomap(n_neighbors=5, n_components=15).fit(X[:n])
        t_peer = time.perf_counter() - t3
        print(f"first {n} frames: pdbv continuous ST-Isomap {t_ours:.1f} s, scikit-learn Isomap {t_peer:.1f} s "
              f"(ratio scikit-learn / pdbv {t_peer / t_ours:.1f}x)")
        result["peer"] = {"frames": n, "pdbv_seconds": t_ours, "sklearn_isomap_seconds": t_peer,
                          "ratio_sklearn_over_pdbv": t_peer / t_ours}
    write_json(args.json, result)


if __name__ == "__main__":
    main()
