"""Pictures of a capture: one frame's silhouettes in every camera, the carved volume from two
viewpoints (PNG bytes, matplotlib, no display)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from pdbv.ingest.figures import png_bytes, pyplot


def _cube_limits(ax, points: np.ndarray) -> None:
    """Equal limits on a 3-D axis's three axes around ``points`` (N, 3), so bodies keep their shape."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-3)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)


def _scale_bar(ax, points: np.ndarray, unit: str = "m") -> float:
    """A vertical bar of a round length (about a quarter of the cloud's height, from 0.05 to
    2 ``unit``) beside ``points`` (N, 3, matplotlib's Z up), labelled with that length: the
    panels have no tick labels, so this is their scale. Returns the length."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    height = float(hi[2] - lo[2]) or 1.0
    length = min((0.05, 0.1, 0.2, 0.25, 0.5, 1.0, 2.0), key=lambda v: abs(v - height / 4))
    x, y = float(lo[0]) - 0.05 * height, float(lo[1])
    ax.plot([x, x], [y, y], [float(lo[2]), float(lo[2]) + length], color="black", lw=3)
    ax.text(x, y, float(lo[2]) + length / 2, f"{length:g} {unit} ", fontsize=8, va="center", ha="right")
    return length


def silhouettes_png(images: Mapping[str, np.ndarray], masks: Mapping[str, np.ndarray], title: str = "") -> bytes:
    """Every camera's image with its silhouette outlined and tinted (one frame)."""
    import cv2

    plt = pyplot()
    names = list(images)
    cols = min(4, len(names))
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, name in zip(axes.ravel(), names, strict=False):
        img = images[name].astype(np.float64)
        m = masks[name].astype(bool)
        img[m] = 0.5 * img[m] + 0.5 * np.array([255.0, 40.0, 40.0])
        contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        out = np.clip(img, 0, 255).astype(np.uint8)
        cv2.drawContours(out, contours, -1, (255, 255, 0), 1)
        ax.imshow(out)
        ax.set_title(f"{name}: {int(m.sum())} px", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return png_bytes(fig)


def volume_png(points: np.ndarray, title: str = "", up_axis: int = 1, max_points: int = 20000, seed: int = 0) -> bytes:
    """The carved voxels (N, 3) as a point cloud from the front and from the side."""
    plt = pyplot()
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(seed).choice(len(pts), max_points, replace=False)]
    # Matplotlib draws z up: put the rig's up axis there.
    order = [a for a in range(3) if a != up_axis] + [up_axis]
    fig = plt.figure(figsize=(9, 4.5))
    for i, azim in enumerate((-90, 0)):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        if len(pts):
            p = pts[:, order]
            shown = ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=1, c=p[:, 2], cmap="viridis", depthshade=False)
            _cube_limits(ax, p)
            _scale_bar(ax, p)
            if i == 1:
                fig.colorbar(shown, ax=ax, fraction=0.03, pad=0.02, label="up, in the rig's frame (m)")
        ax.view_init(elev=10, azim=azim)
        ax.set_box_aspect((1, 1, 1), zoom=1.3)
        ax.set_title("front" if i == 0 else "side", fontsize=9)
        ax.set_xticklabels([])
        ax.set_yticklabels([])
        ax.set_zticklabels([])
    fig.suptitle(f"{title} ({len(points)} voxels)", fontsize=10)
    return png_bytes(fig)


def skeleton_curve_png(points: np.ndarray, intrinsic: np.ndarray, curve, title: str = "", up_axis: int = 1,
                       max_points: int = 6000, seed: int = 0) -> bytes:
    """Three panels: the volume, its intrinsic ("Da Vinci") volume with the principal
    curves, and the skeleton curve in the volume (leaves red, branching nodes orange, the
    root black; a legend says so), each with a scale bar (the intrinsic space's in the
    geodesic metres Isomap keeps)."""
    from matplotlib.lines import Line2D

    plt = pyplot()
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(points), min(len(points), max_points), replace=False)
    order = [a for a in range(3) if a != up_axis] + [up_axis]
    kinds = curve.kinds()
    colors = {"root": "black", "branch": "orange", "leaf": "red", "inner": "tab:blue"}
    fig = plt.figure(figsize=(13.5, 5.2))
    panels = ((points, None, "volume"), (intrinsic, curve.intrinsic, "intrinsic space"), (points, curve.points, "skeleton curve"))
    for i, (cloud, nodes, name) in enumerate(panels):
        ax = fig.add_subplot(1, 3, i + 1, projection="3d")
        p = cloud[pick][:, order]
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=0.6, c="lightgray" if nodes is not None else p[:, 2],
                   alpha=0.35 if nodes is not None else 1.0, depthshade=False)
        if nodes is not None:
            q = nodes[:, order]
            for j, par in enumerate(curve.parents):
                if par >= 0:
                    ax.plot(*zip(q[par], q[j], strict=True), color="tab:blue", lw=1.5)
            ax.scatter(q[:, 0], q[:, 1], q[:, 2], s=[30 if k != "inner" else 6 for k in kinds],
                       c=[colors[k] for k in kinds], depthshade=False)
        _cube_limits(ax, p)
        _scale_bar(ax, p)
        ax.view_init(elev=10, azim=-90)
        ax.set_box_aspect((1, 1, 1), zoom=1.35)  # the default leaves the body small in its panel
        ax.set_title(name, fontsize=9)
        ax.set_xticklabels([])
        ax.set_yticklabels([])
        ax.set_zticklabels([])
    n_leaves = kinds.count("leaf")
    fig.suptitle(f"{title} ({n_leaves} leaves, {kinds.count('branch')} branching nodes)", fontsize=10, y=0.995)
    labels = {"root": "root node", "branch": "branching node", "leaf": "leaf (a limb's end)", "inner": "inner node"}
    fig.legend(handles=[Line2D([], [], color=colors[k], marker="o", ls="", markersize=7 if k != "inner" else 4,
                               label=labels[k]) for k in ("root", "branch", "leaf", "inner")]
               + [Line2D([], [], color="tab:blue", lw=1.5, label="curve edge"),
                  Line2D([], [], color="lightgray", marker=".", ls="", label="voxel")],
               loc="lower center", ncol=6, fontsize=8, frameon=False)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.06, top=0.9, wspace=0.0)
    return png_bytes(fig)


def _front_and_side(fig, cloud: np.ndarray, bones: list, frame: int, cloud_style: dict) -> None:
    """The first two of three panels: ``cloud`` (N, 3, matplotlib's Z up) with ``bones``
    ((start, end, joint name), left limbs red, right blue) seen from the front and the side."""
    for k, azim in enumerate((-90, 0)):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        ax.scatter(cloud[:, 0], cloud[:, 1], cloud[:, 2], depthshade=False, **cloud_style)
        for start, end, joint in bones:
            side = "tab:red" if joint.startswith("left_") else "tab:blue" if joint.startswith("right_") else "black"
            ax.plot(*zip(start, end, strict=True), color=side, lw=2)
        _cube_limits(ax, cloud)
        _scale_bar(ax, cloud)
        ax.view_init(elev=10, azim=azim)
        ax.set_box_aspect((1, 1, 1), zoom=1.3)
        ax.set_title(f"frame {frame}, {'front' if k == 0 else 'side'}", fontsize=9)
        ax.set_xticklabels([])
        ax.set_yticklabels([])
        ax.set_zticklabels([])


def tracking_png(points: np.ndarray, pose: np.ndarray, parents: np.ndarray, joints, residual: np.ndarray,
                 initialised: np.ndarray, voxel_size: float, frame: int, title: str = "", up_axis: int = 1,
                 max_points: int = 6000, seed: int = 0) -> bytes:
    """One frame's volume with the tracked model in it (front and side; left limbs red,
    right blue), and the fit residual of every frame in voxels, the frames initialised from
    NSS marked."""
    plt = pyplot()
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(points), min(len(points), max_points), replace=False)
    order = [a for a in range(3) if a != up_axis] + [up_axis]
    fig = plt.figure(figsize=(13.5, 5.0))
    p, q = np.asarray(points)[pick][:, order], np.asarray(pose)[:, order]
    bones = [(q[par], q[j], joints[j]) for j, par in enumerate(parents) if par >= 0]
    _front_and_side(fig, p, bones, frame, dict(s=0.6, c="lightgray", alpha=0.35))
    ax = fig.add_subplot(1, 3, 3)
    r = np.asarray(residual) / voxel_size
    ax.plot(r, color="black", lw=1)
    init = np.flatnonzero(initialised)
    ax.scatter(init, r[init], color="tab:orange", zorder=3, label="initialised from NSS")
    ax.set_xlabel("frame")
    ax.set_ylabel("fit residual (voxels)")
    ax.legend(fontsize=8)
    fig.suptitle(f"{title} ({len(r) - len(init)} frames tracked, {len(init)} initialised)", fontsize=10)
    fig.subplots_adjust(left=0.0, right=0.97, bottom=0.12, top=0.9, wspace=0.1)
    return png_bytes(fig)


def sensor_tracks_png(tracks: np.ndarray, names, residual: np.ndarray, frame: int, error: np.ndarray | None = None,
                      title: str = "") -> bytes:
    """One frame of localized motes (front and side; motes on joints joined along the body
    model's bones, left red, right blue), and every frame's fit residual and, for a
    simulated session, its error to the truth (cm)."""
    from .sensors import model_joint_motes
    from .tracking import MODEL_PARENTS

    plt = pyplot()
    P = np.asarray(tracks)[frame]
    where = model_joint_motes(list(names))
    fig = plt.figure(figsize=(13.5, 5.0))
    order = [0, 2, 1]  # matplotlib's Z up: the tracks' Y
    q = P[:, order]
    bones = [(q[where[parent]], q[where[joint]], joint) for joint, parent in MODEL_PARENTS.items()
             if parent is not None and joint in where and parent in where]
    _front_and_side(fig, q, bones, frame, dict(s=14, c="dimgray"))
    ax = fig.add_subplot(1, 3, 3)
    ax.plot(100 * np.asarray(residual), color="black", lw=1, label="fit residual of the readings")
    if error is not None:
        ax.plot(100 * np.asarray(error), color="tab:green", lw=1, label="error to the truth (similarity-aligned)")
    ax.set_xlabel("frame")
    ax.set_ylabel("cm")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0.0, right=0.97, bottom=0.12, top=0.9, wspace=0.1)
    return png_bytes(fig)
