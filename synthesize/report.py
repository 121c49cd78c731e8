"""Pictures of synthesized and encoded motion: end effectors over time, coloured by primitive
(after the seed's Fig. 6.5)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def end_effector_report(times: np.ndarray, positions: np.ndarray, names: Sequence[str], primitive: np.ndarray,
                        title: str, reference: np.ndarray | None = None) -> bytes:
    """PNG: each end effector's x, y, z over time on a background coloured by the active
    primitive; ``reference`` (same shape as ``positions``) is drawn dashed (the observed motion)."""
    from pdbv.ingest.figures import png_bytes, pyplot

    plt = pyplot()
    n = positions.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(12, 1.9 * n + 0.8), sharex=True, squeeze=False)
    cmap = plt.get_cmap("tab20")
    edges = np.flatnonzero(np.diff(primitive) != 0) + 1
    spans = list(zip(np.concatenate([[0], edges]), np.concatenate([edges, [len(primitive)]]), strict=True))
    for row in range(n):
        ax = axes[row, 0]
        for a, b in spans:
            p = primitive[a]
            ax.axvspan(times[a], times[min(b, len(times) - 1)], color=cmap(p % 20) if p >= 0 else "0.9",
                       alpha=0.25, lw=0)
        for k, axis in enumerate("xyz"):
            ax.plot(times, positions[:, row, k], lw=0.9, label=axis)
            if reference is not None:
                ax.plot(times, reference[:, row, k], lw=0.7, ls="--", color="0.3")
        ax.set_ylabel(f"{names[row]} (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        if row == 0:
            ax.legend(fontsize=7, loc="upper right", ncol=3)
    axes[-1, 0].set_xlabel("time (s); background: active primitive" + ("; dashed: observed" if reference is not None else ""))
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return png_bytes(fig)
