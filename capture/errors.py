"""Typed errors of the capture package."""

from __future__ import annotations


class CaptureError(ValueError):
    """Input a capture algorithm cannot work with (silhouettes that do not fit their cameras,
    too few volume points, an empty grid, a model without five limbs), with what was expected."""
