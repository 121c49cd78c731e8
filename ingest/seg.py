"""Manual segmentation files (``.seg``).

Format (UTF-8 text, one interval per line)::

    # comments start with '#'; blank lines are ignored
    # start end [label]
    0 120 reach
    120 245
    245 400 wave hello

``start`` and ``end`` are 0-based frame indices, ``start`` inclusive and ``end``
exclusive (the interval covers ``end - start`` frames); columns are separated by any
whitespace; the optional label is the rest of the line. Intervals must be sorted and must
not overlap (gaps are allowed: unsegmented frames). An end past the motion's last frame
is caught by :func:`check_segments` once the frame count is known.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from .errors import SegFileError


@dataclass(frozen=True)
class Segment:
    """Frames ``[start, end)`` of a motion, with an optional label."""

    start: int
    end: int
    label: str = ""


def parse_seg(text: str | bytes, source: str = "<seg>") -> list[Segment]:
    """Parse ``.seg`` text into sorted, non-overlapping segments."""
    if isinstance(text, bytes):
        if b"\x00" in text:
            raise SegFileError("binary data: not a .seg text file", source=source, offset=text.index(b"\x00"))
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise SegFileError(f"not UTF-8 text: {exc.reason}", source=source, offset=exc.start) from None
    segments: list[Segment] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split(None, 2)
        if len(parts) < 2:
            raise SegFileError(f"expected 'start end [label]', found {line[:40]!r}", source=source, line=lineno)
        try:
            start, end = int(parts[0]), int(parts[1])
        except ValueError:
            raise SegFileError(f"start and end must be integers, found {parts[0]!r} {parts[1]!r}",
                               source=source, line=lineno) from None
        if start < 0 or end <= start:
            raise SegFileError(f"need 0 <= start < end, found {start} {end}", source=source, line=lineno)
        if segments and start < segments[-1].end:
            raise SegFileError(
                f"interval {start} {end} overlaps or precedes the previous one "
                f"({segments[-1].start} {segments[-1].end}); intervals must be sorted",
                source=source, line=lineno)
        segments.append(Segment(start, end, parts[2].strip() if len(parts) > 2 else ""))
    if not segments:
        raise SegFileError("no intervals", source=source)
    return segments


def format_seg(segments: list[Segment]) -> str:
    """``.seg`` text for segments (round-trips through :func:`parse_seg`)."""
    lines = ["# pdbv segmentation: start end [label]; 0-based frames, end exclusive"]
    for s in segments:
        lines.append(f"{s.start} {s.end}" + (f" {s.label}" if s.label else ""))
    return "\n".join(lines) + "\n"


def read_seg(path: str | os.PathLike) -> list[Segment]:
    with open(path, "rb") as f:
        return parse_seg(f.read(), source=os.fspath(path))


def write_seg(segments: list[Segment], path: str | os.PathLike) -> None:
    with open(path, "w", encoding="utf-8") as f:
        f.write(format_seg(segments))


def check_segments(segments: list[Segment], n_frames: int, source: str = "<seg>") -> None:
    """Raise :class:`SegFileError` if a segment reaches past ``n_frames``."""
    for s in segments:
        if s.end > n_frames:
            raise SegFileError(f"segment {s.start} {s.end} ends past the motion's {n_frames} frames", source=source)
