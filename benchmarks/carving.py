"""Voxel carving: pdbv's lookup table against open3d's VoxelGrid.carve_silhouette, one run.

Synthetic sessions (capture.synthetic: a capsule body rendered into 8 cameras at 640x480
with open3d's RaycastingScene, JPEG images, sensor noise) are filmed from real takes (a
Bandai Namco gesture and kick from ../shared/data, a bundled CMU walk); silhouettes come
from pdbv's background subtraction on the decoded images. Both carvers get the same
silhouettes and the same 128^3 grid over 2 m; the rig has no lens distortion here because
open3d's carving has no distortion model. Reported per frame: time and IoU against the
ground-truth occupancy (voxel centres inside the capsules). Then pdbv alone with silhouette
holes and with small calibration errors, at T = N and T = N - 1.

    python benchmarks/carving.py [--frames 8] [--resolution 128] [--data DIR] [--json OUT]

``--data DIR`` films 1 s from the start of every take in DIR instead of the three named ones.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from _common import add_data_and_json_arguments, print_table, write_json  # noqa: E402
from _data import BANDAI, folder_takes, use_data, window  # noqa: E402

from pdbv.capture import (  # noqa: E402
    SyntheticRig,
    VoxelGrid,
    build_lookup_table,
    carve,
    occupancy_iou,
    render_session,
    session_silhouettes,
)
from pdbv.capture.body import occupancy  # noqa: E402
from pdbv.capture.silhouettes import SilhouetteParams  # noqa: E402
from pdbv.ingest import Camera, load_bvh, read_session  # noqa: E402
from pdbv.ingest.samples import sample_paths  # noqa: E402

TAKES = [("bandai byebye (gesture)", BANDAI / "dataset-1_byebye_normal_001.bvh", 20),
         ("bandai kick", BANDAI / "dataset-1_kick_normal_001.bvh", 40),
         ("cmu walk 131_01", None, 0)]


def benchmark_grid(body, resolution: int) -> VoxelGrid:
    """2 m cube over the subject's path, standing on its lowest point."""
    pts = np.concatenate([body.starts, body.ends], axis=1).reshape(-1, 3)
    centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
    lo = centre - 1.0
    lo[1] = pts[:, 1].min() - body.radii.max() - 0.05
    return VoxelGrid.from_bounds(np.stack([lo, lo + 2.0]), resolution)


def open3d_carve(masks: dict, cameras: list[Camera], grid: VoxelGrid):
    import open3d as o3d

    size = grid.voxel_size
    n = grid.shape[0]
    vg = o3d.geometry.VoxelGrid.create_dense(np.asarray(grid.origin), np.zeros(3), size, n * size, n * size, n * size)
    for cam in cameras:
        params = o3d.camera.PinholeCameraParameters()
        params.intrinsic = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.K)
        ext = np.eye(4)
        ext[:3, :3], ext[:3, 3] = cam.extrinsics()
        params.extrinsic = ext
        mask = o3d.geometry.Image(np.ascontiguousarray(masks[cam.name].astype(np.float32)))
        vg.carve_silhouette(mask, params, keep_voxels_outside_image=False)
    return vg


def open3d_occupancy(vg, grid: VoxelGrid) -> np.ndarray:
    occ = np.zeros(grid.shape, dtype=bool)
    voxels = vg.get_voxels()
    if not voxels:
        return occ
    idx = np.array([v.grid_index for v in voxels])
    # open3d's indices count from its own origin; place them on our grid by the centres.
    centres = np.asarray(vg.origin) + (idx + 0.5) * vg.voxel_size
    ours = np.floor((centres - np.asarray(grid.origin)) / grid.voxel_size).astype(int)
    ok = np.all((ours >= 0) & (ours < np.asarray(grid.shape)), axis=1)
    occ[tuple(ours[ok].T)] = True
    return occ


def with_holes(masks: dict, rng: np.random.Generator, holes: int = 4, radius: int = 4) -> dict:
    """Each silhouette with ``holes`` discs of background punched into it."""
    import cv2

    out = {}
    for name, m in masks.items():
        m = m.astype(np.uint8).copy()
        ys, xs = np.nonzero(m)
        for i in rng.choice(len(ys), size=min(holes, len(ys)), replace=False) if len(ys) else []:
            cv2.circle(m, (int(xs[i]), int(ys[i])), radius, 0, -1)
        out[name] = m.astype(bool)
    return out


def perturbed(cameras: list[Camera], rng: np.random.Generator, degrees: float = 0.3, metres: float = 0.005):
    """Cameras whose poses are off by a small random rotation and translation (a calibration error)."""
    from scipy.spatial.transform import Rotation

    out = []
    for cam in cameras:
        pose = cam.rig_from_camera.copy()
        axis = rng.normal(size=3)
        rot = Rotation.from_rotvec(np.radians(degrees) * axis / np.linalg.norm(axis)).as_matrix()
        pose[:3, :3] = rot @ pose[:3, :3]
        pose[:3, 3] += rng.normal(size=3) * metres / np.sqrt(3)
        out.append(dataclasses.replace(cam, rig_from_camera=pose))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--resolution", type=int, default=128)
    add_data_and_json_arguments(parser, "A folder of BVH files (its MANIFEST.tsv, else every *.bvh) to film instead of the named takes.")
    args = parser.parse_args()
    if args.data:
        use_data(args.data)
    rng = np.random.default_rng(0)
    rows, robust, records = [], [], []
    for label, path, start in folder_takes() if args.data else TAKES:
        if path is None:
            path = next(p for p in sample_paths() if p.stem == "131_01")
        elif not path.exists():
            print(f"skipping {label}: {path} not found")
            continue
        motion = window(load_bvh(path), start, args.frames, 1.0)
        t0 = time.perf_counter()
        synthetic = render_session(motion, SyntheticRig(distortion=(0.0,) * 5))
        render_s = time.perf_counter() - t0
        session = read_session(synthetic.mcap, label)
        cameras = list(session.cameras.values())
        grid = benchmark_grid(synthetic.body, args.resolution)
        t0 = time.perf_counter()
        table = build_lookup_table(grid, cameras)
        table_s = time.perf_counter() - t0
        sil = session_silhouettes(session, SilhouetteParams())
        truth = [occupancy(synthetic.body, grid, k) for k in range(session.n_frames)]
        n = len(cameras)
        frames = [{c: sil[c][k] for c in session.cameras} for k in range(session.n_frames)]
        results = {}
        for name in ("pdbv T=N", "pdbv T=N-1", "open3d carve_silhouette"):
            times, ious = [], []
            for k, masks in enumerate(frames):
                t0 = time.perf_counter()
                if name.startswith("pdbv"):
                    occ = carve(masks, table, n if name == "pdbv T=N" else n - 1)
                    times.append(time.perf_counter() - t0)
                else:  # timed: a dense grid carved by every camera; not timed: reading its voxels out
                    vg = open3d_carve(masks, cameras, grid)
                    times.append(time.perf_counter() - t0)
                    occ = open3d_occupancy(vg, grid)
                ious.append(occupancy_iou(occ, truth[k]))
            results[name] = (np.median(times), np.mean(ious), np.min(ious))
        base = results["pdbv T=N"][0]
        for name, (t, iou, lo) in results.items():
            records.append({"take": label, "carver": name, "seconds_per_frame": float(t), "ratio_to_pdbv": float(t / base),
                            "iou_mean": float(iou), "iou_min": float(lo)})
            rows.append([label, name, f"{t * 1000:.1f}", f"{t / base:.1f}x", f"{iou:.3f}", f"{lo:.3f}"])
        print(f"{label}: rendered {session.n_frames} frames in {render_s:.1f} s, lookup table {table_s:.2f} s "
              f"({grid.n_voxels} voxels x {n} cameras), open3d / pdbv time {results['open3d carve_silhouette'][0] / base:.0f}x")
        holes = [with_holes(m, rng) for m in frames]
        off_table = build_lookup_table(grid, perturbed(cameras, rng))
        for cond, masks_list, tab in (("clean", frames, table), ("4 holes of r=4 px per image", holes, table),
                                      ("poses off 0.3 deg, 5 mm", frames, off_table)):
            vals = [np.mean([occupancy_iou(carve(m, tab, t), truth[k]) for k, m in enumerate(masks_list)])
                    for t in (n, n - 1)]
            robust.append([label, cond, f"{vals[0]:.3f}", f"{vals[1]:.3f}"])
            records.append({"take": label, "condition": cond, "iou_t_n": float(vals[0]), "iou_t_n_minus_1": float(vals[1])})
    print_table(f"carving, {args.resolution}^3 grid over 2 m, 8 cameras 640x480, time per frame",
                ["take", "carver", "ms / frame", "vs pdbv T=N", "IoU mean", "IoU min"], rows)
    print_table("pdbv carving IoU under silhouette holes and calibration errors", ["take", "condition", "T=N", "T=N-1"],
                robust)
    write_json(args.json, {"resolution": args.resolution, "frames": args.frames, "results": records})


if __name__ == "__main__":
    main()
