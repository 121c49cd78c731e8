"""Sequentially continuous ST-Isomap at the seed's largest input size.

The seed's Input Motion 1 had 22,549 frames of 42 DOF (5.2.1). This runs the continuous
variant on the first 22,549 frames of the Bandai Namco takes laid end to end (42 DOF, take
ends are hard boundaries) with Landmark MDS, and prints its time; run it under
``/usr/bin/time -v`` for the peak memory:

    /usr/bin/time -v python benchmarks/continuous_st_isomap.py [--frames 22549] [--landmarks auto]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _data import stream_42dof  # noqa: E402

from pdbv.derive.isomap import ContinuousSTIsomap  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=22549)
    parser.add_argument("--landmarks", default="auto")
    parser.add_argument("--window", type=int, default=5)
    args = parser.parse_args()
    t0 = time.perf_counter()
    X, clips, names = stream_42dof(args.frames)
    t_load = time.perf_counter() - t0
    landmarks = args.landmarks if args.landmarks == "auto" else int(args.landmarks)
    model = ContinuousSTIsomap(n_neighbors=5, n_components=15, window=args.window, eps_tv=15, c_ctn=10, c_atn=1,
                               landmarks=landmarks, exact_max=3000)
    t1 = time.perf_counter()
    model.fit(X, clips)
    t_fit = time.perf_counter() - t1
    Y = model.embedding_
    print(f"stream: {X.shape[0]} frames x {X.shape[1]} DOF from {len(names)} takes (loaded in {t_load:.1f} s)")
    print(f"fit: {t_fit:.1f} s; landmarks {len(model.landmark_indices_)}; CTN (KNTN) pairs {len(model.ctn_pairs_)}; "
          f"graph components {model.n_graph_components_}; residual variance {model.residual_variance_:.3f}; "
          f"finite: {bool(np.isfinite(Y).all())}")


if __name__ == "__main__":
    main()
