"""The tracker's solver against MINPACK: the same fits, ours and scipy's, in one run.

Each frame of a take is fitted as the tracking fits it (``capture.tracking``): the body model
from the frame before's tracked pose, carried by the volume's shift and held near it, on
the frame's ground-truth occupancy (the take's capsule body at 25 mm voxels, 15 frames over
a second). Every fit runs twice on the same problem: by ``capture.levenberg_marquardt``
(MINPACK's ``lmder`` on normal equations summed from the closed-form Jacobian, what the
tracker uses) and by ``scipy.optimize.least_squares(method="lm")`` (MINPACK itself) on the
dense closed-form Jacobian, the tracker's solver until session 23. Reported per take: the
fits, milliseconds a fit for each and their ratio, the largest difference between the two
solutions (mm), and the share of fits that used the same number of evaluations.

    python benchmarks/tracking_solver.py [--data DIR] [--takes FILE...] [--frames 15] [--json OUT]

Without ``--data``: the byebye, kick and walk of ../shared/data. With it: every BVH file of
the folder (its MANIFEST.tsv's, else all), or ``--takes``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from _common import add_data_and_json_arguments, print_table, write_json  # noqa: E402
from _data import BANDAI, folder_takes, use_data, window  # noqa: E402

from pdbv.capture import VoxelGrid, occupancy, occupied_points  # noqa: E402
from pdbv.capture.body import capsule_body  # noqa: E402
from pdbv.capture.levenberg_marquardt import levenberg_marquardt  # noqa: E402
from pdbv.capture.nss import NonlinearSphericalShells  # noqa: E402
from pdbv.capture.synthetic import capture_volume_of  # noqa: E402

# The fit's internals: this measures its solver, on the problems the tracker poses.
from pdbv.capture.tracking import (  # noqa: E402
    VolumeTrackingParams,
    _frame,
    _FrameFit,
    horizontal_centres,
    track_volumes,
)
from pdbv.ingest import load_bvh  # noqa: E402

DEFAULT_TAKES = ("dataset-1_byebye_normal_001.bvh", "dataset-1_kick_normal_001.bvh", "dataset-1_walk_normal_001.bvh")
VOXEL = 0.025


def compare_take(path: Path, frames: int) -> dict:
    from scipy.optimize import least_squares

    motion = window(load_bvh(path), 0, frames, frames / 15.0)
    body = capsule_body(motion)
    grid = VoxelGrid.from_bounds(capture_volume_of(body), voxel_size=VOXEL)
    volumes = [occupied_points(occupancy(body, grid, t), grid) for t in range(motion.n_frames)]
    params = VolumeTrackingParams()
    tracked = track_volumes(volumes, VOXEL, lambda t: NonlinearSphericalShells().fit_transform(volumes[t]), params)
    centres = horizontal_centres(volumes)
    ours_s, minpack_s, differences, same_evaluations = [], [], [], []
    for t in range(1, len(volumes)):
        start = tracked.positions[t - 1] + (centres[t] - centres[t - 1])
        points, tree = _frame(np.asarray(volumes[t], dtype=np.float64), params)
        problem = _FrameFit(tracked.model, points, tree, VOXEL, params, previous=start)
        t0 = time.perf_counter()
        ours = levenberg_marquardt(problem.residuals, problem.normal_equations, start.ravel(), 1 / 0.05,
                                   params.max_evaluations)
        ours_s.append(time.perf_counter() - t0)
        problem = _FrameFit(tracked.model, points, tree, VOXEL, params, previous=start)
        t0 = time.perf_counter()
        minpack = least_squares(problem.residuals, start.ravel(), jac=problem.jacobian, method="lm", x_scale=0.05,
                                max_nfev=params.max_evaluations)
        minpack_s.append(time.perf_counter() - t0)
        differences.append(float(np.abs(ours.x - minpack.x).max()))
        same_evaluations.append(ours.evaluations == minpack.nfev)
    return {"fits": len(ours_s), "ours_ms_per_fit": 1000 * float(np.mean(ours_s)),
            "minpack_ms_per_fit": 1000 * float(np.mean(minpack_s)),
            "speedup": float(np.sum(minpack_s) / np.sum(ours_s)),
            "max_difference_mm": 1000 * float(np.max(differences)),
            "same_evaluations": float(np.mean(same_evaluations))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_data_and_json_arguments(parser, "A folder of BVH files (default: three takes of ../shared/data).")
    parser.add_argument("--takes", nargs="+", metavar="FILE", help="Only these files of the folder (relative to it).")
    parser.add_argument("--frames", type=int, default=15, help="Frames per take, over frames / 15 seconds.")
    args = parser.parse_args()
    root = use_data(args.data)
    if args.takes:
        paths = [root / t for t in args.takes]
    elif args.data:
        paths = [p for _, p, _ in folder_takes()]
    else:
        paths = [BANDAI / t for t in DEFAULT_TAKES]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise SystemExit(f"no such take: {', '.join(missing)}")
    results = {}
    for path in paths:
        results[path.stem] = compare_take(path, args.frames)
        print(f"{path.stem}: {results[path.stem]['fits']} fits", flush=True)
    rows = [[name, r["fits"], f"{r['ours_ms_per_fit']:.1f}", f"{r['minpack_ms_per_fit']:.1f}", f"{r['speedup']:.2f}x",
             f"{r['max_difference_mm']:.2e}", f"{100 * r['same_evaluations']:.0f}%"] for name, r in results.items()]
    print_table("the tracker's fits: ours (normal equations) against scipy's MINPACK, the same problems",
                ["take", "fits", "ours ms/fit", "MINPACK ms/fit", "MINPACK / ours", "largest difference (mm)",
                 "same evaluations"], rows)
    write_json(args.json, {"takes": results})


if __name__ == "__main__":
    main()
