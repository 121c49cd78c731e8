"""Pictures of synthesized and encoded motion: end effectors over time, coloured by primitive
(after the seed's Fig. 6.5)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def end_effector_report(times: np.ndarray, positions: np.ndarray, names: Sequence[str], primitive: np.ndarray,
                        title: str, reference: np.ndarray | None = None) -> bytes:
    """PNG: each end effector's x, y, z over time (solid) on a background coloured by the
    active primitive, each primitive's span numbered in the top panel and keyed in a legend;
    ``reference`` (same shape as ``positions``) is drawn dashed in the same colours (the
    observed motion)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from pdbv.ingest.figures import png_bytes, pyplot

    plt = pyplot()
    n = positions.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(12, 1.9 * n + 0.8), sharex=True, squeeze=False)
    cmap = plt.get_cmap("tab20")
    edges = np.flatnonzero(np.diff(primitive) != 0) + 1
    spans = list(zip(np.concatenate([[0], edges]), np.concatenate([edges, [len(primitive)]]), strict=True))
    axis_colours = ("tab:blue", "tab:green", "tab:purple")

    def background(p: int):
        return cmap(p % 20) if p >= 0 else "0.9"

    for row in range(n):
        ax = axes[row, 0]
        for a, b in spans:
            ax.axvspan(times[a], times[min(b, len(times) - 1)], color=background(primitive[a]), alpha=0.25, lw=0)
        for k, colour in enumerate(axis_colours):
            ax.plot(times, positions[:, row, k], lw=1.4, color=colour)
            if reference is not None:
                ax.plot(times, reference[:, row, k], lw=1.2, ls=(0, (4, 3)), color=colour, alpha=0.8)
        ax.set_ylabel(f"{names[row]} (m)", fontsize=8)
        ax.tick_params(labelsize=7)
    top = axes[0, 0]
    span = float(times[-1] - times[0]) or 1.0
    for a, b in spans:
        if primitive[a] >= 0 and times[min(b, len(times) - 1)] - times[a] >= 0.02 * span:
            top.text((times[a] + times[min(b, len(times) - 1)]) / 2, 1.01, str(primitive[a]), fontsize=7,
                     ha="center", va="bottom", transform=top.get_xaxis_transform())
    lines = [Line2D([], [], color=c, lw=1.4, label=a) for a, c in zip("xyz", axis_colours, strict=True)]
    lines.append(Line2D([], [], color="0.2", lw=1.4, label="solid: " + ("encoded" if reference is not None
                                                                        else "synthesized")))
    if reference is not None:
        lines.append(Line2D([], [], color="0.2", lw=1.2, ls=(0, (4, 3)), label="dashed: observed"))
    active = sorted({int(p) for p in primitive})
    patches = [Patch(color=background(p), alpha=0.25, label=f"primitive {p}" if p >= 0 else "no primitive")
               for p in active[:30]]
    if len(active) > 30:
        patches.append(Patch(color="white", label=f"... {len(active) - 30} more"))
    fig.legend(handles=lines + patches, loc="lower center", ncol=min(10, len(lines) + len(patches)), fontsize=7,
               frameon=False, title="lines; background: the active primitive (numbered above the top panel)",
               title_fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title, fontsize=11)
    rows_of_legend = int(np.ceil((len(lines) + len(patches)) / 10))
    fig.tight_layout(rect=(0, 0.03 + 0.035 * rows_of_legend, 1, 1))
    return png_bytes(fig)
