"""Markerless capture accuracy: synthetic sessions filmed from real takes, carved, then
nonlinear spherical shells (NSS) and model and motion capture, against the source skeleton.

Per take (a Bandai Namco gesture and kick from ../shared/data, the bundled CMU walk): a
synthetic session (8 cameras, 640x480, JPEG, noise, lens distortion), silhouettes by
background subtraction, carving at T = N on the default grid (128 voxels along the capture
volume's longest side), NSS per frame, then the three passes. Reported: leaves found per
frame, limb-tip error (leaves matched one to one to head, hands and feet), topology
consistency, the derived joints' error against the source skeleton's joints (one to one,
and each derived joint to its nearest source joint), time per frame, and the seed's failure
modes: over-segmentation (derived joints against source joints; joints at branching nodes
and at the root) and noise between frames (joint jitter before and after the low-pass). "Limbs apart":
the frames in which no forearm, shank or the head comes within two voxels of another limb
or the trunk in the source pose, the frames whose volume can show five limbs. A Bandai
Namco dance joins the three takes the issue names: its limbs stand apart more often.
NSS also runs on the ground-truth occupancy, to tell carving errors from NSS errors.

Then model-based tracking (capture.tracking) of the same volumes, per take: the share of
frames with a pose whose fit residual is at most 1.5 voxels (``pose_rate``), the tracked
joints' mean distance to the source joints of the same canonical name (``joint_error_mm``,
per joint ``joint_error_mm_by_joint``; left and right as the take's better labelling, since
a volume shows no face; ``joint_error_mm_limbs`` the mean over the hips, knees, ankles,
shoulders, elbows and wrists only: where a rig puts its pelvis, neck and head joints along
the spine is its own convention: in ../shared/data the CMU skeleton's root sits 97 mm above
its hips' line and the Bandai Namco one's 22 mm, benchmarks/README.md), the head's,
hands' and feet's tips against the source body's (``tip_error_mm``), frames whose other
labelling is closer (``label_swaps``), the IoU of the tracked capsules' occupancy with the
true occupancy, joint jitter against the per-frame NSS motion's, the tracking's time per
frame (``ms_per_frame``: all of it over the take's frames; of it ``acquisition_s``, the
model's sizes and first pose, a cost per take, and ``ms_per_frame_after_acquisition``), and the mean joint error of the pybullet humanoid imitating the tracked motion pinned
(``imitation_error_rad``; beside it the source motion's own, ``source_imitation_error_rad``:
what the servos can follow of the take at all). Last, the same volumes tracked with the
model's bones and braces set to the source skeleton's (``joint_error_mm_source_lengths``,
``tip_error_mm_source_lengths``): how much of the error is the model's sizes, not the
tracking; and the least joint error any pose of the tracked model reaches against the
source's joints (``joint_error_mm_model_bound``): the part of the error no tracking with
that model can remove.

Then a survey of the seed's own regime ("limbs very distinct from each other"): every frame
whose limbs stand apart in the first 2 s of the Bandai Namco takes of three styles, NSS on
its ground-truth volume with the defaults (the seed's 25 shells, noise branches under 3
shells) and with 40 shells (under 4): the frames in which it finds the five limbs (five
leaves, each within 12 cm of a different limb tip). The "normal" takes chose the 40 / 4;
"active" and "happy" are held out. "Five limbs found" in the first table is the same test.

With ``--repeats K`` each take's tracking runs K more times on its voxel centres moved by
a seeded 1e-7 m: nothing physical changes, but each frame is thinned on another grid cell
(an equally valid input), and single takes' errors move by up to tens of millimetres
(benchmarks/README.md, session 23). The spread is printed and in the JSON (``*_repeats``).

    python benchmarks/capture_accuracy.py [--frames 30] [--seconds 2] [--data DIR [--takes FILE...]] [--repeats K] [--json OUT]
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
from _data import BANDAI, SHARED, bandai_takes, folder_takes, use_data, window  # noqa: E402

from pdbv.capture import (  # noqa: E402
    SyntheticRig,
    VoxelGrid,
    build_lookup_table,
    carve,
    occupancy,
    occupied_points,
    render_session,
    session_silhouettes,
)
from pdbv.capture.body import capsule_body, limb_tips, limbs_touching  # noqa: E402
from pdbv.capture.model import capture_motion, matched_joint_errors  # noqa: E402
from pdbv.capture.nss import NonlinearSphericalShells  # noqa: E402
from pdbv.capture.silhouettes import SilhouetteParams  # noqa: E402
from pdbv.capture.synthetic import capture_volume_of  # noqa: E402
from pdbv.capture.tracking import TIPS, BodyModel, VolumeTrackingParams, mirrored, track_volumes  # noqa: E402
from pdbv.ingest import canonical_joint_positions, load_bvh, read_session  # noqa: E402
from pdbv.ingest.samples import sample_paths  # noqa: E402
from pdbv.ingest.skeletons import BODY_JOINTS  # noqa: E402

TAKES = [("bandai byebye (gesture)", BANDAI / "dataset-1_byebye_normal_001.bvh", 0),
         ("bandai kick", BANDAI / "dataset-1_kick_normal_001.bvh", 120),
         ("bandai dance-short", BANDAI / "dataset-1_dance-short_normal_001.bvh", 600),
         ("cmu walk 131_01", None, 0)]


def tip_errors(curves, tips: dict) -> np.ndarray:
    from scipy.optimize import linear_sum_assignment

    true = np.stack(list(tips.values()), axis=1)  # (F, 5, 3)
    out = []
    for t, c in enumerate(curves):
        if not len(c.leaves):
            continue
        d = np.linalg.norm(c.points[c.leaves][:, None] - true[t][None], axis=-1)
        r, k = linear_sum_assignment(d)
        out.extend(d[r, k])
    return np.array(out)


THIN_SHELLS = {"n_shells": 40, "min_branch_shells": 4}
# The limbs' joints, which every rig puts where the limb turns (where it puts the spine's
# joints is its own convention).
LIMB_JOINTS = ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")


def five_limbs_found(curve, tips: np.ndarray, within: float = 0.12) -> bool:
    """Five leaves, each within ``within`` metres of a different one of the five ``tips`` (5, 3)."""
    if len(curve.leaves) != 5:
        return False
    d = np.linalg.norm(curve.points[curve.leaves][:, None] - tips[None], axis=-1)
    return bool(np.all(d.min(axis=0) < within))


def limbs_apart_survey(styles: tuple, settings: tuple = ({}, THIN_SHELLS), frames: int = 30,
                       seconds: float = 2.0) -> list:
    """Rows (styles, takes, frames apart, then per NSS setting: frames with the five limbs found)."""
    cases = []
    rows = [r for r in bandai_takes() if r["style"] in styles]
    for row in rows:
        motion = load_bvh(SHARED / row["path"])
        motion = window(motion, 0, frames, min(seconds, 0.95 * motion.n_frames / motion.frame_rate))
        body = capsule_body(motion)
        grid = VoxelGrid.from_bounds(capture_volume_of(body), 128)
        tips = limb_tips(motion)
        for k in np.flatnonzero(~limbs_touching(motion, gap=2 * grid.voxel_size)):
            cases.append((occupied_points(occupancy(body, grid, k), grid), np.stack([t[k] for t in tips.values()])))
    out = [" + ".join(styles), len(rows), len(cases)]
    for options in settings:
        found = sum(five_limbs_found(NonlinearSphericalShells(**options).fit_transform(points), true)
                    for points, true in cases)
        out.append(f"{found} ({found / max(len(cases), 1) * 100:.0f}%)")
    return out


TIP_OF = {"head_end": "head", "left_wrist_end": "left_wrist", "right_wrist_end": "right_wrist",
          "left_ankle_end": "left_ankle", "right_ankle_end": "right_ankle"}


def side_errors(tracked, motion) -> dict:
    """A track's joint and tip errors against its source, per frame (metres), with the take's
    sides: the better of the two left/right labellings over the whole take (a volume shows no
    face); a label swap is a frame where the other is better."""
    model, P = tracked.model, tracked.positions
    canon = canonical_joint_positions(motion)
    names = [j for j in model.joints if j in canon]
    source = np.stack([canon[j] for j in names], axis=1)
    swapped_all = np.stack([mirrored(model, p) for p in P])

    def pick(Q, joints):
        return np.stack([Q[:, model.joints.index(j)] for j in joints], axis=1)

    own_joints = np.linalg.norm(pick(P, names) - source, axis=-1)
    other_joints = np.linalg.norm(pick(swapped_all, names) - source, axis=-1)
    own, other = own_joints.mean(axis=1), other_joints.mean(axis=1)
    mirror = other.mean() < own.mean()
    Q = swapped_all if mirror else P
    tips = limb_tips(motion)
    tip = np.mean([np.linalg.norm(Q[:, model.joints.index(t)] - tips[TIP_OF[t]], axis=1) for t in TIPS], axis=0)
    per_joint = (other_joints if mirror else own_joints).mean(axis=0)
    return {"joint": other if mirror else own, "tip": tip, "swaps": int(((other < own) != mirror).sum()),
            "per_joint": dict(zip(names, per_joint.tolist(), strict=True)), "mirror": bool(mirror)}


def model_bound(tracked, motion, mirror: bool) -> np.ndarray:
    """The least joint error (metres, per frame) any pose of the tracked model reaches: each
    frame's joints fitted by least squares to the source's corresponding joints, the model's
    bones and braces held at their lengths, from the tracked pose (with the sides
    :func:`side_errors` chose). What is left of the tracked error above it is the tracking's;
    the bound itself is the model's sizes and the two skeletons' conventions (where each
    places a joint in the body), which no volume shows."""
    from scipy.optimize import least_squares

    model = tracked.model
    canon = canonical_joint_positions(motion)
    names = [j for j in model.joints if j in canon]
    index = np.array([model.joints.index(j) for j in names])
    a, b, lengths = model.pairs()
    errors = []
    for t, pose in enumerate(tracked.positions):
        start = mirrored(model, pose) if mirror else pose
        target = np.stack([canon[j][t] for j in names])

        def residuals(x, target=target):
            X = x.reshape(-1, 3)
            # Lengths held 100 times as hard as a joint is pulled: within a millimetre.
            return np.concatenate([(X[index] - target).ravel(),
                                   100.0 * (np.linalg.norm(X[b] - X[a], axis=1) - lengths)])

        X = least_squares(residuals, start.ravel()).x.reshape(-1, 3)
        errors.append(np.linalg.norm(X[index] - target, axis=1).mean())
    return np.array(errors)


def source_lengths_model(model: BodyModel, motion) -> BodyModel:
    """``model`` with its bones and braces the source skeleton's (median over the take; the
    tips the capsule body's): what the tracking does when the body's sizes are known."""
    canon, tips = canonical_joint_positions(motion), limb_tips(motion)

    def at(joint: str) -> np.ndarray:
        return tips[TIP_OF[joint]] if joint in TIP_OF else canon[joint]

    def length(a: int, b: int) -> float:
        return float(np.median(np.linalg.norm(at(model.joints[a]) - at(model.joints[b]), axis=1)))

    lengths = model.lengths.copy()
    for j in model.bones:
        lengths[j] = length(model.parents[j], j)
    braces = np.array([length(a, b) for a, b in model.braces])
    return dataclasses.replace(model, lengths=lengths, brace_lengths=braces)


def tracking_scores(volumes: list, grid, motion, nss_motion, curves: list, truth_occupancy: list,
                    repeats: int = 0) -> dict:
    """Model-based tracking of one take's volumes against its source: the issue's per-take
    figures (sides as :func:`side_errors` takes them), and the same tracking with the
    source's bone lengths given (``*_source_lengths``: how much of the error is the model's
    sizes rather than the tracking). With ``repeats``, the take is tracked again that many
    times on its voxel centres moved by a seeded 1e-7 m (``*_repeats``): nothing physical
    changes, but the grid that thins each frame lands on another cell, an equally valid
    input, and the spread says how much of the take's figure is chance."""
    from pdbv.capture import CapsuleBody

    points = [occupied_points(v, grid) for v in volumes]
    asked = []

    def curve_of(t: int):
        asked.append(t)
        return curves[t]

    params = VolumeTrackingParams()
    first = []

    def progress(done: int, total: int) -> None:
        if done == 1:
            first.append(time.perf_counter())

    t0 = time.perf_counter()
    tracked = track_volumes(points, grid.voxel_size, curve_of, params, progress=progress)
    seconds = time.perf_counter() - t0
    # Until the first frame is tracked: the model's acquisition (its sizes, its first pose),
    # a cost per take however long the take is.
    acquisition = first[0] - t0
    model, P = tracked.model, tracked.positions
    errors = side_errors(tracked, motion)
    source_model = source_lengths_model(model, motion)
    known = side_errors(track_volumes(points, grid.voxel_size, lambda t: curves[t], params, model=source_model),
                        motion)
    repeated = []
    for seed in range(1, repeats + 1):
        rng = np.random.default_rng(seed)
        moved = [p + rng.normal(0.0, 1e-7, p.shape) for p in points]
        repeated.append(side_errors(track_volumes(moved, grid.voxel_size, lambda t: curves[t], params), motion))
    bones = model.bones
    body = CapsuleBody([model.joints[j] for j in bones], P[:, model.parents[bones]], P[:, bones], model.radii[bones])
    iou = [float((occupancy(body, grid, t) & truth_occupancy[t]).sum() / (occupancy(body, grid, t) | truth_occupancy[t]).sum())
           for t in range(len(P))]
    nss_pos = nss_motion.joint_positions()

    def jitter(X):
        return float(np.linalg.norm(np.diff(X, 2, axis=0), axis=-1).mean() * 1000)

    good = tracked.residual <= params.reinit_residual * grid.voxel_size
    # The captured motion on the humanoid, pinned: how closely its PD servos follow it, and
    # how closely they follow the source motion itself (the bound a fast take sets).
    from pdbv.capture.tracking import motion_from_track
    from pdbv.synthesize.humanoid import track
    from pdbv.synthesize.retarget import retarget_to_humanoid

    rollout = track(retarget_to_humanoid(motion_from_track(tracked, motion.frame_rate)))
    source_rollout = track(retarget_to_humanoid(motion))
    return {"pose_rate": float(good.mean()), "joint_error_mm": float(errors["joint"].mean() * 1000),
            "tip_error_mm": float(errors["tip"].mean() * 1000), "label_swaps": errors["swaps"],
            "joint_error_mm_repeats": [float(e["joint"].mean() * 1000) for e in repeated],
            "tip_error_mm_repeats": [float(e["tip"].mean() * 1000) for e in repeated],
            "label_swaps_repeats": [int(e["swaps"]) for e in repeated],
            "joint_error_mm_source_lengths": float(known["joint"].mean() * 1000),
            "joint_error_mm_model_bound": float(model_bound(tracked, motion, errors["mirror"]).mean() * 1000),
            "tip_error_mm_source_lengths": float(known["tip"].mean() * 1000),
            "ms_per_frame": seconds / len(P) * 1000, "iou": float(np.mean(iou)),
            "acquisition_s": acquisition,
            "ms_per_frame_after_acquisition": (seconds - acquisition) / max(len(P) - 1, 1) * 1000,
            "joint_error_mm_by_joint": {j: e * 1000 for j, e in errors["per_joint"].items()},
            "joint_error_mm_limbs": float(np.mean([e for j, e in errors["per_joint"].items()
                                                   if j.split("_", 1)[-1] in LIMB_JOINTS]) * 1000),
            "jitter_mm_per_frame2": jitter(P), "nss_jitter_mm_per_frame2": jitter(nss_pos),
            "initialised_frames": int(tracked.initialised.sum()), "nss_frames": len(set(asked)),
            "residual_voxels_median": float(np.median(tracked.residual) / grid.voxel_size), "frames": len(P),
            "imitation_error_rad": float(rollout.metrics["mean_joint_error_rad"]),
            "source_imitation_error_rad": float(source_rollout.metrics["mean_joint_error_rad"]),
            # The sizes the tracking chose and the source skeleton's, metres.
            "model_sizes_m": sizes(model), "source_sizes_m": sizes(source_model)}


def sizes(model: BodyModel) -> dict:
    """The sizes :func:`pdbv.capture.tracking.choose_sizes` reads, metres."""
    return {"arm": model.arm_length, "shoulder_width": model.shoulder_width, "trunk": model.trunk_length}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--seconds", type=float, default=2.0)
    add_data_and_json_arguments(parser, "A folder of BVH files (its MANIFEST.tsv, else every *.bvh) to film "
                                        "instead of the named takes.")
    parser.add_argument("--takes", nargs="+", metavar="FILE", help="Only these files of the folder (paths relative to it, or names).")
    parser.add_argument("--repeats", type=int, default=0, metavar="K",
                        help="Track each take K more times on its voxels moved by a seeded 1e-7 m (another thinning "
                             "of each frame, an equally valid input): how much of a take's figure is chance.")
    args = parser.parse_args()
    root = use_data(args.data)
    takes = folder_takes() if args.data else TAKES
    if args.takes:
        wanted = set(args.takes)
        takes = [t for t in takes if t[0] in wanted or (t[1] is not None and
                                                         (t[1].name in wanted or str(t[1].relative_to(root)) in wanted))]
        if not takes:
            raise SystemExit(f"--takes {args.takes}: none of them in {root}")
    rows, joints_rows, failure_rows, timing, tracking_rows, spread_rows = [], [], [], [], [], []
    result: dict = {"takes": {}}
    for label, path, start in takes:
        if path is None:
            path = next(p for p in sample_paths() if p.stem == "131_01")
        elif not path.exists():
            print(f"skipping {label}: {path} not found")
            continue
        motion = window(load_bvh(path), start, args.frames, args.seconds)
        synthetic = render_session(motion, SyntheticRig())
        session = read_session(synthetic.mcap, label)
        cameras = list(session.cameras.values())
        grid = VoxelGrid.from_bounds(synthetic.capture_volume, 128)
        table = build_lookup_table(grid, cameras)
        t0 = time.perf_counter()
        sil = session_silhouettes(session, SilhouetteParams())
        t_sil = time.perf_counter() - t0
        t0 = time.perf_counter()
        volumes = [carve({c: sil[c][k] for c in session.cameras}, table, len(cameras)) for k in range(session.n_frames)]
        t_carve = time.perf_counter() - t0
        tips = limb_tips(motion)
        apart = ~limbs_touching(motion, gap=2 * grid.voxel_size)
        canon = canonical_joint_positions(motion)
        source = np.stack([canon[j] for j in BODY_JOINTS if j in canon], axis=1)
        truth = [occupancy(synthetic.body, grid, k) for k in range(session.n_frames)]
        for source_name, occ in (("carved T=N", volumes), ("ground truth", truth)):
            t0 = time.perf_counter()
            curves = [NonlinearSphericalShells().fit_transform(occupied_points(o, grid)) for o in occ]
            t_nss = (time.perf_counter() - t0) / len(curves)
            t0 = time.perf_counter()
            captured, model, maps = capture_motion(curves, motion.frame_rate)
            t_mmc = time.perf_counter() - t0
            scores = tracking_scores(occ, grid, motion, captured, curves, truth, args.repeats)
            result["takes"].setdefault(label, {})["carved" if source_name.startswith("carved") else "ground_truth"] = scores
            tracking_rows.append([label, source_name, f"{scores['pose_rate'] * 100:.0f}%",
                                  f"{scores['joint_error_mm']:.0f} / {scores['joint_error_mm_limbs']:.0f}",
                                  f"{scores['tip_error_mm']:.0f}", scores["label_swaps"], f"{scores['iou']:.2f}",
                                  f"{scores['jitter_mm_per_frame2']:.1f} / {scores['nss_jitter_mm_per_frame2']:.1f}",
                                  f"{scores['initialised_frames']} / {scores['nss_frames']}", f"{scores['ms_per_frame']:.0f} ({scores['acquisition_s']:.1f} s + "
                                  f"{scores['ms_per_frame_after_acquisition']:.0f})",
                                  f"{scores['imitation_error_rad']:.3f} / {scores['source_imitation_error_rad']:.3f}",
                                  f"{scores['joint_error_mm_source_lengths']:.0f} / {scores['tip_error_mm_source_lengths']:.0f}",
                                  f"{scores['joint_error_mm_model_bound']:.0f}"])
            if args.repeats:
                J, T = scores["joint_error_mm_repeats"], scores["tip_error_mm_repeats"]
                spread_rows.append([label, source_name, f"{scores['joint_error_mm']:.1f} / {scores['tip_error_mm']:.1f}",
                                    f"{np.mean(J):.1f} ({min(J):.1f}-{max(J):.1f})",
                                    f"{np.mean(T):.1f} ({min(T):.1f}-{max(T):.1f})",
                                    " ".join(str(k) for k in scores["label_swaps_repeats"])])
            leaves = np.array([len(c.leaves) for c in curves])
            found = np.array([five_limbs_found(c, np.stack([t[k] for t in tips.values()])) for k, c in enumerate(curves)])
            tip = tip_errors(curves, tips)
            mode = np.bincount(leaves).argmax()
            seen = np.mean([[x is not None for x in mp] for mp in maps])
            rows.append([label, source_name, f"{(leaves == 5).mean() * 100:.0f}%", f"{found.mean() * 100:.0f}%",
                         f"{found[apart].mean() * 100:.0f}% of {apart.sum()}" if apart.any() else "-",
                         " ".join(f"{n}:{c}" for n, c in enumerate(np.bincount(leaves)) if c),
                         f"{np.mean(tip) * 1000:.0f}", f"{np.median(tip) * 1000:.0f}",
                         f"{(leaves == mode).mean() * 100:.0f}%", f"{seen * 100:.0f}%"])
            pos = captured.joint_positions()
            one_to_one = matched_joint_errors(pos, source)
            nearest = np.linalg.norm(pos[:, :, None] - source[:, None], axis=-1).min(axis=2)
            joints_rows.append([label, source_name, captured.skeleton.n_joints, len(model.parents),
                                f"{one_to_one.mean() * 1000:.0f}", f"{nearest.mean() * 1000:.0f}",
                                f"{np.median(nearest) * 1000:.0f}"])
            if source_name.startswith("carved"):
                timing.append([label, f"{t_sil / len(curves) * 1000:.0f}", f"{t_carve / len(curves) * 1000:.0f}",
                               f"{t_nss * 1000:.0f}", f"{t_mmc / len(curves) * 1000:.0f}",
                               f"{(t_sil + t_carve + t_mmc) / len(curves) * 1000 + t_nss * 1000:.0f}"])
                unique = [len(np.unique(np.round(p, 6), axis=0)) for p in pos]
                names = captured.skeleton.names
                branch_joints = sum(1 for n in names if n.endswith("_end"))
                root_gap = np.linalg.norm(source - pos[:, :1], axis=-1).min(axis=1).mean()
                raw = np.stack([c.points[0] for c in curves])
                jitter_raw = np.linalg.norm(np.diff(raw, 2, axis=0), axis=1).mean()
                jitter = np.linalg.norm(np.diff(pos[:, 0], 2, axis=0), axis=1).mean()
                failure_rows.append([label, f"{np.mean(unique):.1f}", source.shape[1], branch_joints,
                                     f"{root_gap * 1000:.0f}", f"{jitter_raw * 1000:.1f}", f"{jitter * 1000:.1f}"])
        print(f"{label}: {session.n_frames} frames, grid {grid.shape} of {grid.voxel_size * 1000:.1f} mm")
    print_table("NSS leaves and limb tips", ["take", "volume", "5 leaves", "five limbs found", "found, limbs apart",
                                            "leaves: frames",
                                            "tip err mean (mm)",
                                            "tip err median (mm)", "frames with the mode's leaves",
                                            "model branches seen"], rows)
    print_table("model and motion capture: derived joints against the source skeleton's",
                ["take", "volume", "joints", "branches", "one-to-one err (mm)", "nearest err mean (mm)",
                 "nearest err median (mm)"], joints_rows)
    print_table("model-based tracking (capture.tracking) against the source skeleton",
                ["take", "volume", "pose rate", "joint err: all / limbs (mm)", "tip err (mm)", "label swaps", "IoU vs truth",
                 "jitter tracked / NSS motion (mm/frame^2)", "initialised / NSS frames", "tracking ms/frame (acquisition + ms/frame after)",
                 "imitate pinned: tracked / source (rad)", "joint / tip err, source's lengths (mm)",
                 "joint err, best pose of the model (mm)"],
                tracking_rows)
    if args.repeats:
        print_table(f"the tracking's spread over {args.repeats} equally valid inputs (voxels moved by 1e-7 m)",
                    ["take", "volume", "joint / tip err as run (mm)", "joint err over repeats: mean (range)",
                     "tip err over repeats: mean (range)", "label swaps per repeat"], spread_rows)
    print_table("time per frame on carved volumes (ms)", ["take", "silhouettes", "carving", "NSS", "passes 1-3",
                                                          "end to end"], timing)
    if BANDAI.exists() and not args.data:
        survey = [limbs_apart_survey(("normal",)), limbs_apart_survey(("active", "happy"))]
        print_table("the seed's regime: ground-truth volumes of frames whose limbs stand apart, five limbs found",
                    ["styles", "takes", "frames apart", "default: 25 shells, noise < 3", "40 shells, noise < 4"],
                    survey)
    print_table("failure modes (carved volumes)", ["take", "derived joint positions / frame", "source joints",
                                                   "branching joints", "root to nearest source joint (mm)",
                                                   "root jitter raw (mm/frame^2)", "after low-pass"], failure_rows)
    write_json(args.json, result)


if __name__ == "__main__":
    main()
