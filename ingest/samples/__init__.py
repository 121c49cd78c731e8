"""Sample motion data that ships with pdbv (CMU Graphics Lab files; see ``cmu/NOTICE``)."""

from __future__ import annotations

from pathlib import Path

SAMPLES_DIR = Path(__file__).parent


def sample_paths() -> list[Path]:
    """The bundled sample BVH files, sorted by name."""
    return sorted((SAMPLES_DIR / "cmu").glob("*.bvh"))


def sample_notice() -> str:
    """The attribution that must accompany the sample data."""
    return (SAMPLES_DIR / "cmu" / "NOTICE").read_text(encoding="utf-8")
