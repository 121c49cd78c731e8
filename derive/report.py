"""Pictures of a derivation, rendered to PNG bytes (matplotlib, no display).

Modelled on the seed's figures: the distance matrix with its CTN structure (Fig. 5.2),
the 3-D embedding with groups coloured and transitions drawn, the transition matrix, and
segment assignments across meta levels (Fig. 5.13).
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

import numpy as np

from pdbv.ingest.figures import png_bytes, pyplot


def _figure(*args, **kwargs):
    plt = pyplot()
    return plt, plt.figure(*args, **kwargs)


def _png(plt, fig) -> bytes:
    return png_bytes(fig, tight=True)


def derivation_report(embedding: np.ndarray, labels: np.ndarray, clips: np.ndarray, distances: np.ndarray | None,
                      ctn_pairs: np.ndarray | None, transitions: np.ndarray, title: str,
                      levels: Sequence[np.ndarray] = ()) -> bytes:
    """One PNG with four panels: distances (CTN pairs marked), embedding, transitions, levels.

    Parameters
    ----------
    embedding : ndarray (N, d)
    labels : ndarray (N,)
        Primitive group of each segment.
    clips : ndarray (N,)
    distances : ndarray (N, N) or None
        Geodesic distances (shown with segments in temporal order).
    ctn_pairs : ndarray (P, 2) or None
    transitions : ndarray (G, G)
        Transition probabilities.
    title : str
    levels : sequence of ndarray (N,)
        Group labels per meta level (primitive level first).
    """
    plt, fig = _figure(figsize=(15, 11))
    n_groups = int(labels.max() + 1) if len(labels) else 0
    cmap = plt.get_cmap("tab20" if n_groups > 10 else "tab10")
    colors = cmap(np.arange(n_groups) % cmap.N)

    ax = fig.add_subplot(2, 2, 1)
    if distances is not None:
        shown = np.where(np.isfinite(distances), distances, np.nan)
        im = ax.imshow(shown, cmap="viridis", interpolation="nearest")
        fig.colorbar(im, ax=ax, fraction=0.046, label="geodesic distance")
        if ctn_pairs is not None and len(ctn_pairs):
            ax.scatter(ctn_pairs[:, 1], ctn_pairs[:, 0], s=3, c="red", marker="s", label="CTN pairs")
            ax.scatter(ctn_pairs[:, 0], ctn_pairs[:, 1], s=3, c="red", marker="s")
            ax.legend(loc="upper right", fontsize=7, markerscale=3)
        ax.set_title("distance matrix (segments in time order)", fontsize=10)
    else:
        ax.text(0.5, 0.5, "landmark embedding:\nno N x N matrix", ha="center", va="center")
        ax.set_axis_off()

    ax = fig.add_subplot(2, 2, 2, projection="3d")
    y = embedding[:, :3] if embedding.shape[1] >= 3 else np.hstack([embedding, np.zeros((len(embedding), 3 - embedding.shape[1]))])
    same = np.flatnonzero(clips[1:] == clips[:-1])
    # One collection for every transition line: one plot call each took seconds at 1,000s.
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    ax.add_collection3d(Line3DCollection(np.stack([y[same], y[same + 1]], axis=1), colors="0.75", linewidths=0.5,
                                         zorder=1))
    ax.scatter(y[:, 0], y[:, 1], y[:, 2], c=colors[labels], s=18, depthshade=False, zorder=2)
    ax.set_title(f"embedding (first 3 of {embedding.shape[1]} dims): {n_groups} groups, transitions in grey",
                 fontsize=10)
    for setter, k in ((ax.set_xlabel, 1), (ax.set_ylabel, 2), (ax.set_zlabel, 3)):
        setter(f"dimension {k}", fontsize=8)

    ax = fig.add_subplot(2, 2, 3)
    im = ax.imshow(transitions, cmap="magma", vmin=0, vmax=1, interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.046, label="P(next group | group)")
    ax.set_xlabel("to group")
    ax.set_ylabel("from group")
    ax.set_title("transition probabilities", fontsize=10)

    ax = fig.add_subplot(2, 2, 4)
    rows = [np.asarray(r, dtype=int) for r in (list(levels) or [labels])]
    # Each id one colour in every row (the embedding's for the primitives), and each run of
    # one id labelled with it: the strip is its own key.
    strip_colors = cmap(np.arange(cmap.N))
    ax.imshow(strip_colors[np.array(rows) % cmap.N], aspect="auto", interpolation="nearest")
    # Up to 120 segments a cell is wide enough for its id; past that only runs of several.
    shortest, size = (1, 6) if len(labels) <= 120 else (len(labels) // 60, 7)
    for r, row in enumerate(rows):
        edges = np.flatnonzero(np.diff(row) != 0) + 1
        for a, b in zip(np.concatenate([[0], edges]), np.concatenate([edges, [len(row)]]), strict=True):
            if b - a >= shortest:
                ax.text((a + b - 1) / 2, r, str(row[a]), ha="center", va="center", fontsize=size, rotation=90)
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels(["primitive"] + [f"meta level {k}\nbehaviour" for k in range(2, len(rows) + 1)], fontsize=8)
    ax.set_xlabel("segment (time order)")
    for b in np.flatnonzero(clips[1:] != clips[:-1]):
        ax.axvline(b + 0.5, color="black", lw=0.6)
    ax.set_title(f"group of each segment at each level, written on each run (clip boundaries black; "
                 f"colours repeat every {cmap.N} ids)", fontsize=9)
    fig.suptitle(title, fontsize=12)
    return _png(plt, fig)


# The primitives a vocabulary's picture draws: those with the most exemplars.
REPORT_PRIMITIVES = 6


def vocabulary_report(vocabulary, length: int, dof_names: Sequence[str], base_motion, title: str,
                      max_primitives: int = REPORT_PRIMITIVES) -> bytes:
    """Flowfields in their first three principal components (seed Figs. 5.7-5.12: yellow to
    red along the flow, exemplars blue) and interpolated hand paths against the exemplars'
    (Fig. 5.20), for the ``max_primitives`` primitives with the most exemplars (the title
    says how many of how many)."""
    from matplotlib.lines import Line2D

    from pdbv.ingest import features_to_motion
    from pdbv.ingest.features import end_effector_indices

    prims = vocabulary.primitives.to_pylist()
    total = len(prims)
    prims = sorted(prims, key=lambda r: -r["exemplars"])[:max_primitives]
    plt, fig = _figure(figsize=(4.2 * len(prims), 8.2))
    red = plt.get_cmap("autumn_r")
    D = len(dof_names)
    for col, row in enumerate(prims):
        p = row["primitive"]
        ff = vocabulary.models[p]
        traj = ff.trajectories_
        n_ex = row["exemplars"]
        flat = traj.reshape(-1, D)
        mean = flat.mean(axis=0)
        _, _, vt = np.linalg.svd(flat - mean, full_matrices=False)
        axes3 = vt[:3] if len(vt) >= 3 else np.vstack([vt, np.zeros((3 - len(vt), D))])
        ax = fig.add_subplot(2, len(prims), col + 1, projection="3d")
        for t, tr in enumerate(traj):
            pc = (tr - mean) @ axes3.T
            if t < n_ex:
                ax.plot(pc[:, 0], pc[:, 1], pc[:, 2], color="tab:blue", lw=1.2)
            else:
                ax.scatter(pc[:, 0], pc[:, 1], pc[:, 2], c=red(np.linspace(0, 1, len(pc))), s=2, depthshade=False)
        ax.set_title(f"primitive {p}: {n_ex} exemplars, {len(traj) - n_ex} samples", fontsize=9)
        ax.tick_params(labelsize=6)
        for setter, k in ((ax.set_xlabel, 1), (ax.set_ylabel, 2), (ax.set_zlabel, 3)):
            setter(f"PC {k}", fontsize=7, labelpad=-2)
        ax2 = fig.add_subplot(2, len(prims), len(prims) + col + 1)
        idx, names = end_effector_indices(base_motion)
        wrist = [i for i, n in zip(idx, names, strict=True) if n == "right_wrist"] or idx[:1]
        if wrist:
            for t, tr in enumerate(traj):
                m = features_to_motion(tr, dof_names, base_motion)
                w = m.joint_positions()[:, wrist[0]]
                ax2.plot(w[:, 0], w[:, 1], color="tab:blue" if t < n_ex else "tab:red",
                         lw=1.2 if t < n_ex else 0.5, alpha=1.0 if t < n_ex else 0.5)
            ax2.set_aspect("equal", adjustable="datalim")
        ax2.set_title("right hand path (x, y; m): exemplars blue, samples red", fontsize=8)
        ax2.tick_params(labelsize=6)
    shown = (f"the {len(prims)} primitives with the most exemplars, of {total}" if len(prims) < total
             else f"all {total} primitives")
    fig.suptitle(f"{title}\n{shown}; flowfields in their first 3 principal components", fontsize=12)
    fig.legend(handles=[Line2D([], [], color="tab:blue", lw=1.5, label="exemplar"),
                        Line2D([], [], color=red(0.0), marker="o", ls="", label="sample, at its start"),
                        Line2D([], [], color=red(1.0), marker="o", ls="", label="sample, at its end")],
               loc="upper left", bbox_to_anchor=(0.005, 0.995), fontsize=8, frameon=False)
    del length
    return _png(plt, fig)


def feature_report_png(views, lowpass_hz: float) -> bytes:
    """A PNG of each clip's z-function over time (where it pauses, with the seed's 2 x mean
    threshold) and its hands' paths seen from the front.

    Parameters
    ----------
    views : sequence of (clip name, FeatureView)
    lowpass_hz : float
        The z-function's low-pass cut-off, Hz.
    """
    from .zfunction import z_function

    plt = pyplot()
    views = list(views)
    fig, axes = plt.subplots(len(views), 2, figsize=(12, 2.2 * len(views) + 0.6), squeeze=False,
                             gridspec_kw={"width_ratios": [3, 1]})
    for row, (clip, view) in enumerate(views):
        z = z_function(view.values, view.frame_rate, lowpass_hz)
        t = np.arange(len(z)) / view.frame_rate
        ax = axes[row, 0]
        ax.plot(t, z, lw=1.0, color="tab:blue")
        ax.axhline(2 * z.mean(), color="tab:red", lw=0.8, ls="--", label="2 x mean (seed threshold)")
        ax.set_title(f"{clip}: z-function, {len(view.dof_names)} DOF, {view.frame_rate:g} fps", fontsize=9, loc="left")
        ax.set_ylabel("rad²/s²", fontsize=8)
        ax.tick_params(labelsize=7)
        if row == len(views) - 1:
            ax.set_xlabel("time (s)", fontsize=8)
        if row == 0:
            ax.legend(fontsize=7, loc="upper right")
        ax2 = axes[row, 1]
        for e, name in enumerate(view.end_effector_names):
            if name.endswith("wrist"):
                ax2.plot(view.end_effectors[:, e, 0], view.end_effectors[:, e, 1], lw=0.8, label=name)
        ax2.set_aspect("equal", adjustable="datalim")
        ax2.set_title("hand paths, front view (x, y; m)", fontsize=8)
        if row == 0:
            ax2.legend(fontsize=6, loc="best")
        ax2.tick_params(labelsize=6)
    fig.suptitle(f"{len(views)} motions: joint-angle speed (z-function) and hand paths", fontsize=11)
    fig.tight_layout()
    return png_bytes(fig)


def _confusion_panel(ax, confusion: dict) -> None:
    """True labels (rows) against what the vocabulary read them as: each row's shares as
    shades, its counts written in the cells."""
    labels, counts = confusion["labels"], np.asarray(confusion["counts"], dtype=np.float64)
    shares = counts / np.maximum(counts.sum(axis=1, keepdims=True), 1.0)
    image = ax.imshow(shares, cmap="Blues", vmin=0.0, vmax=1.0)
    size = 7 if len(labels) <= 8 else 5
    for i, j in zip(*np.nonzero(counts), strict=True):
        ax.text(j, i, f"{int(counts[i, j])}", ha="center", va="center", fontsize=size,
                color="white" if shares[i, j] > 0.6 else "black")
    ax.set_xticks(range(len(labels)), labels, rotation=60, fontsize=size)
    ax.set_yticks(range(len(labels)), labels, fontsize=size)
    ax.set_xlabel("read as", fontsize=7)
    ax.set_ylabel("true label", fontsize=7)
    ax.set_title("vocabulary's classification, every held-out group\n(takes; shade: share of the row)",
                 fontsize=8)
    ax.figure.colorbar(image, ax=ax, fraction=0.046, pad=0.04).ax.tick_params(labelsize=6)


def evaluation_report(summary: dict, folds: Sequence[dict]) -> bytes:
    """A PNG of a vocabulary's scores: primitive purity beside the baselines at the same group
    count and chance, cross-style sharing, meta-level ARI, classification accuracy per
    held-out group for the vocabulary and the baselines, and which labels the vocabulary
    read as which (over every held-out group)."""
    from .evaluation import describe_choices

    plt, fig = _figure(figsize=(18, 4.6))
    axes = fig.subplots(1, 4, gridspec_kw={"width_ratios": [1, 1, 1.3, 1.1]})
    prim = summary.get("primitives")
    if prim is None:
        for ax in axes:
            ax.axis("off")
        axes[1].text(0.5, 0.5, summary.get("warning", "no labels"), ha="center", va="center", wrap=True)
        return _png(plt, fig)
    names = ["vocabulary", "PCA (matched)", "spatial Isomap (matched)", "chance"]
    values = [prim["purity"], prim["baselines"]["pca"]["purity_matched"],
              prim["baselines"]["isomap"]["purity_matched"], prim["chance_purity"]]
    axes[0].bar(names, values, color=["tab:blue", "tab:gray", "tab:gray", "lightgray"])
    axes[0].set_ylim(0, 1)
    axes[0].set_title(f"{prim['count']} primitives: purity vs activity", fontsize=9)
    axes[0].tick_params(axis="x", labelsize=7, rotation=20)
    shares = {"cross-take pairs": prim.get("cross_take_share"), "cross-style pairs": prim.get("cross_style_share"),
              "cross-style precision": prim.get("cross_style_precision")}
    meta = (summary.get("meta") or {}).get("levels") or []
    shares.update({f"meta level {m['level']} ARI": m["ari"] for m in meta})
    keys = [k for k, v in shares.items() if v is not None]
    axes[1].barh(keys, [shares[k] for k in keys], color="tab:green")
    axes[1].set_xlim(min(0.0, *[shares[k] for k in keys]) if keys else 0, 1)
    axes[1].set_title("shared across takes and styles; meta levels", fontsize=9)
    axes[1].tick_params(labelsize=7)
    if folds:
        held = [f["held_out"] for f in folds]
        x = np.arange(len(held))
        c = summary["classification"]
        nn_keys = sorted(k for k in c if k.startswith("nn_pca") and c[k] is not None)
        keys = ["vocabulary", *nn_keys, "majority"]
        colors = ["tab:blue", "tab:orange", "tab:red", "tab:purple"][:len(keys) - 1] + ["lightgray"]
        width = 0.8 / len(keys)
        for k, (key, color) in enumerate(zip(keys, colors, strict=True)):
            axes[2].bar(x + (k - (len(keys) - 1) / 2) * width, [f.get(key) or 0 for f in folds], width,
                        color=color, label=key)
        axes[2].set_xticks(x, held, rotation=60, fontsize=6)
        axes[2].set_ylim(0, 1)
        axes[2].legend(fontsize=7)
        nn_text = ", ".join(f"{k.replace('nn_pca', '1-NN PCA').replace('_', ' ')} {c[k]:.2f}" for k in nn_keys)
        decoded = describe_choices(c)
        # The weights, and the views' within a member, on lines of their own.
        decoded = decoded.replace("; ", ";\n").replace(" (views", "\n(views") if decoded else ""
        lines = [f"classification, unseen {c['group_column']}: vocabulary {c['vocabulary']:.2f}",
                 *(f"(compared by {decoded})".split("\n") if decoded else []),
                 f"{nn_text}, majority {c['majority']:.2f}"]
        # Short lines, so that the title stays over its own panel.
        axes[2].set_title("\n".join(textwrap.fill(line, 60) for line in lines), fontsize=8)
    else:
        axes[2].axis("off")
    confusion = (summary.get("classification") or {}).get("confusion")
    if confusion and confusion["labels"]:
        _confusion_panel(axes[3], confusion)
    else:
        axes[3].axis("off")
    # At the left, over the first panel: the classification's title reaches higher.
    fig.suptitle(f"{summary['takes']} takes, {summary['segments']} segments "
                 f"({summary['segments_per_take']:.1f} per take)", fontsize=10, x=0.01, ha="left")
    return _png(plt, fig)
