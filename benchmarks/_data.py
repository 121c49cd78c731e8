"""Real motion data for the benchmarks: Bandai Namco takes from ../shared/data when present."""

from __future__ import annotations

import csv
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pdbv.ingest import NormalizeParams, feature_view, load_bvh, normalize, resample  # noqa: E402

SHARED = Path(os.environ.get("PDBV_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
BANDAI = SHARED / "bandai-namco-1"
# 14 joints x 3 = 42 DOF: trunk, head, arms and hips (the seed's 42-DOF idea, no root motion),
# by canonical name, so that any known skeleton gives them (on the Bandai Namco takes: Spine,
# Chest, Neck, Head, Shoulder/UpperArm/LowerArm/Hand _L and _R, UpperLeg_L, UpperLeg_R).
CANONICAL_42 = ("spine", "chest", "neck", "head",
                *(f"{side}_{j}" for side in ("left", "right") for j in ("collar", "shoulder", "elbow", "wrist")),
                "left_hip", "right_hip")

_root = SHARED


def use_data(folder: str | Path | None) -> Path:
    """Read takes from ``folder`` (``--data``; default ../shared/data): BVH files listed in its
    MANIFEST.tsv (column ``path`` or ``file``), or every ``*.bvh`` under it when it has none."""
    global _root
    _root = Path(folder) if folder else SHARED
    if not _root.is_dir():
        raise SystemExit(f"--data {_root}: not a folder")
    return _root


def manifest() -> list[dict]:
    """The data folder's takes as manifest rows (``path`` relative to the folder), sorted."""
    listing = _root / "MANIFEST.tsv"
    if listing.exists():
        with open(listing, newline="") as f:
            rows = [dict(r) for r in csv.DictReader(f, delimiter="\t")]
        for r in rows:
            r["path"] = r.get("path") or r.get("file") or ""
        rows = [r for r in rows if r["path"].lower().endswith(".bvh")]
    else:
        rows = [{"path": str(p.relative_to(_root)), "label": "", "style": ""} for p in _root.rglob("*.bvh")]
    return sorted(rows, key=lambda r: r["path"])


def folder_takes() -> list[tuple[str, Path, int]]:
    """Every take of the data folder (``--data``) as ``(label, path, start frame)``: what the
    capture benchmarks film when given a folder instead of their named takes."""
    return [(Path(r["path"]).stem, _root / r["path"], 0) for r in manifest()]


def bandai_takes(labels: list[str] | None = None) -> list[dict]:
    """Manifest rows with the given activity labels (all if None), sorted; on ../shared/data
    its Bandai Namco takes, as the figures in benchmarks/README.md were measured."""
    rows = manifest()
    if _root == SHARED:
        rows = [r for r in rows if r["path"].startswith("bandai-namco-1/")]
    rows = [r for r in rows if labels is None or r.get("label") in labels]
    if not rows:
        raise SystemExit(f"no takes{' labelled ' + ', '.join(labels) if labels else ''} in {_root}")
    return rows


def canonical_joints(motion, names) -> list[str]:
    """The skeleton's own names of the canonical joints ``names`` (those it has), in that order."""
    from pdbv.ingest.skeletons import family_of

    family = family_of(motion.skeleton.names, motion.metadata)
    if family is None:
        raise SystemExit(f"{motion.metadata.get('source', 'a take')}: unknown skeleton, no canonical joint names")
    by_canonical = {c: name for name, c in family.canonical.items() if name in motion.skeleton.names}
    return [by_canonical[c] for c in names if c in by_canonical]


def joints_42(motion) -> list[str]:
    """The skeleton's names of :data:`CANONICAL_42`."""
    return canonical_joints(motion, CANONICAL_42)


def load_features(row: dict, joints=None, include_root: bool = False):
    """A take's motion and its joint-angle features (exponential map) for ``joints`` (default
    the 42-DOF set, :func:`joints_42`)."""
    motion = load_bvh(_root / row["path"])
    view = feature_view(motion, joints=joints or joints_42(motion), include_root=include_root)
    return motion, view


def stream_42dof(n_frames: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The first ``n_frames`` frames of the data's takes laid end to end (42 DOF), clip ids."""
    parts, clips, names = [], [], []
    total = 0
    for k, row in enumerate(bandai_takes()):
        _, view = load_features(row)
        take = view.values[: n_frames - total]
        parts.append(take)
        clips.append(np.full(len(take), k))
        names.append(row["path"])
        total += len(take)
        if total >= n_frames:
            break
    return np.vstack(parts), np.concatenate(clips), names


__all__ = ["BANDAI", "CANONICAL_42", "NormalizeParams", "bandai_takes", "canonical_joints", "folder_takes", "load_features", "normalize", "stream_42dof",
           "use_data"]


def window(motion, start: int, n: int, seconds: float):
    """``n`` frames over about ``seconds`` from frame ``start``, at the rate that spacing gives."""
    stride = max(1, int(round(seconds * motion.frame_rate / n)))
    return resample(motion.with_frames(slice(start, start + n * stride)), motion.frame_rate / stride).with_frames(
        slice(0, n))
