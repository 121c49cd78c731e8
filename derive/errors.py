"""Typed errors of the derive package."""

from __future__ import annotations


class DeriveError(ValueError):
    """Input that a derive algorithm cannot work with (too few points, NaN, K >= N, ...),
    with what was expected."""
