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
# 14 joints x 3 = 42 DOF: trunk, head, arms and hips (the seed's 42-DOF idea, no root motion).
JOINTS_42 = ["Spine", "Chest", "Neck", "Head", "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
             "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R", "UpperLeg_L", "UpperLeg_R"]


def manifest() -> list[dict]:
    with open(SHARED / "MANIFEST.tsv") as f:
        return [r for r in csv.DictReader(f, delimiter="\t") if r["path"].startswith("bandai-namco-1/")]


def bandai_takes(labels: list[str] | None = None) -> list[dict]:
    """Manifest rows of Bandai takes with the given activity labels (all if None), sorted."""
    if not BANDAI.exists():
        raise SystemExit(f"the Bandai Namco takes are not at {BANDAI} (set PDBV_SHARED_DATA)")
    rows = manifest()
    return sorted((r for r in rows if labels is None or r["label"] in labels), key=lambda r: r["path"])


def load_features(row: dict, joints=JOINTS_42, include_root: bool = False):
    """A take's motion and its joint-angle features (exponential map) for ``joints``."""
    motion = load_bvh(SHARED / row["path"])
    view = feature_view(motion, joints=joints, include_root=include_root)
    return motion, view


def stream_42dof(n_frames: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The first ``n_frames`` frames of Bandai takes laid end to end (42 DOF), clip ids."""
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


__all__ = ["BANDAI", "JOINTS_42", "NormalizeParams", "bandai_takes", "load_features", "normalize", "stream_42dof"]


def window(motion, start: int, n: int, seconds: float):
    """``n`` frames over about ``seconds`` from frame ``start``, at the rate that spacing gives."""
    stride = max(1, int(round(seconds * motion.frame_rate / n)))
    return resample(motion.with_frames(slice(start, start + n * stride)), motion.frame_rate / stride).with_frames(
        slice(0, n))
