"""Pictures of a capture: one frame's silhouettes in every camera, the carved volume from two
viewpoints (PNG bytes, matplotlib, no display)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ingest.figures import png_bytes, pyplot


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
            ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=1, c=p[:, 2], cmap="viridis", depthshade=False)
            lo, hi = p.min(axis=0), p.max(axis=0)
            mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-3)
            ax.set_xlim(mid[0] - half, mid[0] + half)
            ax.set_ylim(mid[1] - half, mid[1] + half)
            ax.set_zlim(mid[2] - half, mid[2] + half)
        ax.view_init(elev=10, azim=azim)
        ax.set_title("front" if i == 0 else "side", fontsize=9)
        ax.set_xticklabels([])
        ax.set_yticklabels([])
        ax.set_zticklabels([])
    fig.suptitle(f"{title} ({len(points)} voxels)", fontsize=10)
    return png_bytes(fig)
