"""How tight an 8-camera visual hull can be: carving with perfect silhouettes, rig by rig.

The silhouettes are the ray-cast body itself (no background subtraction, no JPEG, no lens
distortion), so whatever the IoU against the ground-truth occupancy misses is the visual hull's
excess: space that every camera sees inside the silhouette though no body is there (between
an arm and the trunk, between the legs). Rigs differ in distance, camera heights (one height,
or every other camera at a second one) and azimuths: evenly spaced (cameras face each other in
pairs along four shared lines) or each camera on its own line (``SyntheticRig.distinct_lines``,
the default). Same takes and frames as benchmarks/carving.py, 128^3 over 2 m, T = N.

    python benchmarks/visual_hull_rigs.py [--frames 8] [--quick] [--data DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from _common import add_data_and_json_arguments, print_table, write_json  # noqa: E402
from _data import folder_takes, use_data, window  # noqa: E402
from carving import TAKES, benchmark_grid  # noqa: E402

from pdbv.capture import SyntheticRig, build_lookup_table, carve, occupancy_iou, rig_cameras  # noqa: E402
from pdbv.capture.body import capsule_body, occupancy  # noqa: E402
from pdbv.capture.synthetic import BodyRenderer, capture_volume_of  # noqa: E402
from pdbv.ingest import load_bvh  # noqa: E402
from pdbv.ingest.samples import sample_paths  # noqa: E402


def rigs(quick: bool) -> dict[str, SyntheticRig]:
    base = SyntheticRig(distortion=(0.0,) * 5)
    out = {"default (distinct lines, 3 m, 2.5 m)": base,
           "previous (even, 3 m, 4.0 / 1.6 m)": dataclasses.replace(base, distinct_lines=False, camera_height=1.6,
                                                                    high_camera_height=4.0)}
    if quick:
        return out
    for lines in (True, False):
        for distance in (2.5, 3.0, 4.0):
            for low, high in ((2.0, 2.0), (2.5, 2.5), (3.0, 3.0), (2.0, 3.0), (1.5, 3.5), (2.5, 4.0)):
                name = f"{'distinct' if lines else 'even'}, {distance} m, {low} / {high} m"
                out[name] = dataclasses.replace(base, distinct_lines=lines, distance=distance, camera_height=low,
                                                high_camera_height=high)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--quick", action="store_true", help="only the default and the previous rig")
    add_data_and_json_arguments(parser, "A folder of BVH files (its MANIFEST.tsv, else every *.bvh) to film instead of the named takes.")
    args = parser.parse_args()
    if args.data:
        use_data(args.data)
    candidates = rigs(args.quick)
    ious: dict[str, dict[str, float]] = {name: {} for name in candidates}
    labels = []
    for label, path, start in folder_takes() if args.data else TAKES:
        if path is None:
            path = next(p for p in sample_paths() if p.stem == "131_01")
        elif not path.exists():
            print(f"skipping {label}: {path} not found")
            continue
        labels.append(label)
        motion = window(load_bvh(path), start, args.frames, 1.0)
        body = capsule_body(motion)
        volume = capture_volume_of(body)
        centre = volume.mean(axis=0)
        grid = benchmark_grid(body, 128)
        truth = [occupancy(body, grid, k) for k in range(motion.n_frames)]
        for name, rig in candidates.items():
            cameras = rig_cameras(rig, centre, look_height=float(np.clip(centre[1], 0.5, 1.2)))
            renderer = BodyRenderer(body, cameras, rig)
            table = build_lookup_table(grid, cameras)
            ious[name][label] = float(np.mean([occupancy_iou(carve(renderer.masks(k), table, len(cameras)),
                                                             truth[k]) for k in range(motion.n_frames)]))
        print(f"{label}: {len(candidates)} rigs", flush=True)
    order = sorted(candidates, key=lambda n: -min(ious[n].values()))
    rows = [[name, *(f"{ious[name][t]:.3f}" for t in labels), f"{min(ious[name].values()):.3f}"] for name in order]
    print_table("visual hull IoU with perfect silhouettes, 8 cameras, T = N (best worst take first)",
                ["rig (azimuths, distance, heights)", *labels, "worst"], rows)
    write_json(args.json, {"frames": args.frames, "iou": ious, "order": order})


if __name__ == "__main__":
    main()
