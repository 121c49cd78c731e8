"""Figures as PNG bytes, headless: the one matplotlib helper every package's pictures use.

It lives here, at the bottom of the dependency graph, so that ``capture``, ``derive`` and
``synthesize`` (which may not import each other's reports) share it.
"""

from __future__ import annotations

import io


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def png_bytes(fig, dpi: int = 90, tight: bool = False) -> bytes:
    """A figure as PNG bytes; the figure is closed."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight" if tight else None)
    pyplot().close(fig)
    return buf.getvalue()
