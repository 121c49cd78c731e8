"""BVH (Biovision Hierarchy) reading and writing.

Two levels:

- :class:`BvhFile` is the file as written: joints with offsets and channel lists in source
  units, and the ``(frames, channels)`` array of channel values. :func:`parse_bvh` /
  :func:`read_bvh` and :func:`format_bvh` / :func:`write_bvh` convert it to and from bytes.
- :func:`bvh_to_motion` and :func:`motion_to_bvh` convert between a :class:`BvhFile` and the
  canonical :class:`~ingest.motion.Motion` (metres, quaternions).

Accepted: ROOT/JOINT/End Site blocks, braces on their own line or after a name, 0 to 6
channels per joint (each of X/Y/Z position/rotation at most once, any order, different
orders per joint), joint names with spaces, colons or dots, values separated by any
whitespace, LF or CRLF line ends. Several ROOTs in one file are supported: each is a root
of the skeleton (``parents == -1``), in file order.

Refused, with a :class:`~ingest.errors.IngestError` naming file and line: binary data,
missing or extra braces, unknown keywords or channel names, a CHANNELS count that does not
match its names, duplicate joint names, ``Frames: 0``, a Frames count that does not match the
rows present, rows with the wrong number of values, non-numeric, NaN or infinite values.
Memory is bounded by the data present, never by the declared frame count.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from . import quaternion
from .errors import BvhDataError, BvhSyntaxError, NotTextError, UnsupportedError
from .motion import (
    POSITION_CHANNELS,
    ROTATION_CHANNELS,
    EndSite,
    Motion,
    Skeleton,
    continuous_quaternions,
)
from .skeletons import detect_family, resolve_units, unit_scale

VALID_CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CHANNEL_LOOKUP = {c.lower(): c for c in VALID_CHANNELS}
_MOTION_RE = re.compile(rb"(?m)^[ \t]*MOTION[ \t]*\r?$")
_FRAMES_RE = re.compile(r"^\s*Frames\s*:\s*(\S+)\s*$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^\s*Frame\s+Time\s*:\s*(\S+)\s*$", re.IGNORECASE)
_NTSC_RATES = (23.976, 29.97, 59.94, 119.88)
# A number as BVH writers write it: Python's float() also takes "1_0", "infinity" and " 1 ".
_NUMBER_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_NUMBER_BYTES_RE = re.compile(rb"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_BOM = b"\xef\xbb\xbf"
_NON_SPACE = re.compile(rb"\S")


def _number(text: str) -> float:
    """A BVH number; ValueError for anything else (``1_0``, ``"1.0"``, ``nan``)."""
    if not _NUMBER_RE.fullmatch(text):
        raise ValueError(f"not a number: {text[:30]!r}")
    return float(text)


@dataclass
class BvhJoint:
    """One ROOT or JOINT block: name, parent index (-1 for a root), offset, channel names."""

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple
    line: int = 0


@dataclass
class BvhFile:
    """A BVH file's content in source units.

    Attributes
    ----------
    joints : list of BvhJoint
        In file order (parents before children).
    end_sites : list of (int, ndarray)
        Parent joint index and offset of each ``End Site``.
    values : ndarray, shape (F, C)
        Channel values per frame, in the order of the joints' channel lists.
    frame_time : float
        Seconds per frame, as written.
    frame_rate : float
        Frames per second; snapped to an exact rate when the written frame time is that
        rate's rounding (``0.0083333`` -> 120), see :func:`snap_frame_rate`.
    frame_rate_snapped : bool
    source : str
    """

    joints: list
    end_sites: list
    values: np.ndarray
    frame_time: float
    frame_rate: float
    frame_rate_snapped: bool = False
    source: str = "<bvh>"
    notes: list = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def n_channels(self) -> int:
        return int(sum(len(j.channels) for j in self.joints))

    def channel_names(self) -> list[str]:
        """``"<joint>.<channel>"`` for every column of :attr:`values`."""
        return [f"{j.name}.{c}" for j in self.joints for c in j.channels]


def snap_frame_rate(frame_time_text: str) -> tuple[float, bool]:
    """The frame rate a written ``Frame Time`` stands for.

    A frame time written with ``d`` decimals is taken to be ``1/r`` rounded to ``d``
    decimals for an integer rate ``r`` (or an NTSC rate such as 29.97); when one or more
    such rates exist, the one nearest ``1/frame_time`` is returned with ``True``.
    Otherwise ``1/frame_time`` is returned unchanged with ``False``.
    """
    value = float(frame_time_text)
    mantissa = frame_time_text.lower().split("e")[0]
    decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
    if "e" in frame_time_text.lower():
        decimals -= int(frame_time_text.lower().split("e")[1])
    raw = 1.0 / value
    half_ulp = 0.5 * 10.0 ** (-decimals) * (1 + 1e-9)
    best = None
    for rate in (*range(1, 1001), *_NTSC_RATES):
        if abs(1.0 / rate - value) <= half_ulp and (best is None or abs(rate - raw) < abs(best - raw)):
            best = rate
    if best is None:
        return raw, False
    return float(best), not math.isclose(best, raw, rel_tol=0, abs_tol=1e-12)


def _decode_hierarchy(data: bytes, source: str) -> str:
    nul = data.find(b"\x00")
    if nul != -1:
        raise NotTextError("binary data (NUL byte): not a BVH text file", source=source, offset=nul)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        controls = sum(b < 9 or 13 < b < 32 for b in data[:4096])
        if controls:
            raise NotTextError("binary data: not a BVH text file", source=source, offset=exc.start) from None
        # Old exporters write Latin-1 joint names; that is text, not garbage.
        return data.decode("latin-1")


def _parse_hierarchy(text: str, source: str) -> tuple[list[BvhJoint], list]:
    """The joints and end sites of a HIERARCHY section (``text`` ends before ``MOTION``)."""
    return _HierarchyParser(source).parse(text.splitlines())


class _HierarchyParser:
    """A HIERARCHY section, a token at a time: one handler per keyword, each taking the rest
    of its line and returning what is left of it (a line may hold several tokens, as in
    ``End Site { OFFSET 0 1 0 }``)."""

    def __init__(self, source: str):
        self.source = source
        self.joints: list[BvhJoint] = []
        self.end_sites: list = []
        # Open blocks: ("joint", index) or ("end", index into end_sites).
        self.stack: list[tuple[str, int]] = []
        self.pending: tuple[str, int] | None = None  # declared, expecting its '{'
        self.current: tuple[str, int] | None = None
        self.names: dict[str, int] = {}
        self.seen_root = False
        self.lineno = 0

    def fail(self, msg: str, lineno: int | None = None) -> None:
        raise BvhSyntaxError(msg, source=self.source, line=lineno or self.lineno)

    def parse(self, lines: list[str]) -> tuple[list[BvhJoint], list]:
        started = False
        for self.lineno, raw in enumerate(lines, 1):
            line = raw.strip()
            if not started:
                if not line:
                    continue
                if line.upper() != "HIERARCHY":
                    self.fail(f"expected 'HIERARCHY' as the first line, found {line[:40]!r}")
                started = True
                continue
            while line:
                line = self._token(line)
        last = len(lines)
        if not started:
            raise BvhSyntaxError("empty file: expected 'HIERARCHY'", source=self.source, line=1)
        if self.pending is not None or self.stack:
            self.fail(f"HIERARCHY ends with {len(self.stack) + (self.pending is not None)} unclosed block(s): "
                      "missing '}'", last)
        if not self.seen_root:
            self.fail("HIERARCHY has no ROOT", last)
        return self.joints, [(p, o) for p, o in self.end_sites]

    def _token(self, line: str) -> str:
        if line.startswith("{"):
            return self._open(line[1:].strip())
        if line.startswith("}"):
            return self._close(line[1:].strip())
        if self.pending is not None:
            self.fail(f"expected '{{' after {self.pending[0]} declaration, found {line[:40]!r}")
        word, _, rest = line.partition(" ")
        if "\t" in word:
            word, _, more = word.partition("\t")
            rest = (more + " " + rest).strip()
        rest = rest.strip()
        key = word.upper()
        if key in ("ROOT", "JOINT"):
            return self._joint(key, rest)
        handler = {"END": self._end_site, "OFFSET": self._offset, "CHANNELS": self._channels}.get(key)
        if handler is not None:
            return handler(rest, line)
        if key == "HIERARCHY":
            self.fail("second HIERARCHY keyword")
        self.fail(f"unknown keyword {word[:40]!r} in HIERARCHY (expected ROOT, JOINT, End Site, OFFSET, CHANNELS, "
                  "'}')")
        return ""

    def _open(self, rest: str) -> str:
        if self.pending is None:
            self.fail("unexpected '{' (no ROOT, JOINT or End Site before it)")
        self.stack.append(self.pending)
        self.current, self.pending = self.pending, None
        return rest

    def _close(self, rest: str) -> str:
        if self.pending is not None:
            self.fail(f"expected '{{' to open {self.pending[0]} block, found '}}'")
        if not self.stack:
            self.fail("unmatched '}'")
        kind, index = self.stack.pop()
        if kind == "joint" and self.joints[index].offset is None:
            self.fail(f"joint {self.joints[index].name!r} has no OFFSET")
        if kind == "end" and self.end_sites[index][1] is None:
            self.fail("End Site has no OFFSET")
        self.current = self.stack[-1] if self.stack else None
        return rest

    def _in_joint(self) -> bool:
        return bool(self.stack) and self.current is not None and self.current[0] == "joint"

    def _joint(self, key: str, rest: str) -> str:
        opens = rest.endswith("{")
        if opens:
            rest = rest[:-1].strip()
        if not rest or "{" in rest or "}" in rest:
            self.fail(f"{key} needs a joint name")
        if key == "ROOT":
            if self.stack:
                self.fail("ROOT inside another joint's block (missing '}'?)")
            parent = -1
            self.seen_root = True
        else:
            if not self._in_joint():
                self.fail("JOINT outside a ROOT or JOINT block")
            parent = self.current[1]
        if rest in self.names:
            self.fail(f"duplicate joint name {rest[:60]!r} (first at line {self.joints[self.names[rest]].line})")
        self.names[rest] = len(self.joints)
        self.joints.append(BvhJoint(rest, parent, None, (), self.lineno))
        self.pending = ("joint", len(self.joints) - 1)
        return "{" if opens else ""

    def _end_site(self, rest: str, line: str) -> str:
        # "End Site", "End Site {", or a whole block on one line: "End Site { OFFSET 0 1 0 }"
        if rest[:4].lower() != "site" or (rest[4:5] and rest[4:5] not in " \t{"):
            self.fail(f"expected 'End Site', found {line[:40]!r}")
        if not self._in_joint():
            self.fail("End Site outside a joint block")
        self.end_sites.append((self.current[1], None))
        self.pending = ("end", len(self.end_sites) - 1)
        return rest[4:].strip()

    def _offset(self, rest: str, line: str) -> str:
        if self.current is None:
            self.fail("OFFSET outside a joint block")
        parts = rest.replace("}", " } ").split()
        tail = ""
        if "}" in parts:
            cut = parts.index("}")
            tail, parts = " ".join(parts[cut:]), parts[:cut]
        if len(parts) != 3:
            self.fail(f"OFFSET needs 3 numbers, found {len(parts)}")
        try:
            off = np.array([_number(p) for p in parts])
        except ValueError:
            self.fail(f"OFFSET values must be numbers, found {rest[:60]!r}")
        if not np.all(np.isfinite(off)):
            self.fail(f"OFFSET values must be finite, found {rest[:60]!r}")
        kind, index = self.current
        if kind == "joint":
            if self.joints[index].offset is not None:
                self.fail(f"second OFFSET for joint {self.joints[index].name!r}")
            self.joints[index].offset = off
        else:
            self.end_sites[index] = (self.end_sites[index][0], off)
        return tail

    def _channels(self, rest: str, line: str) -> str:
        if self.current is None or self.current[0] != "joint":
            self.fail("CHANNELS outside a joint block")
        parts = rest.split()
        if not parts:
            self.fail("CHANNELS needs a count and channel names")
        if not parts[0].isdigit():
            self.fail(f"CHANNELS count must be an integer, found {parts[0][:30]!r}")
        count, given = int(parts[0]), parts[1:]
        if count != len(given):
            self.fail(f"CHANNELS says {count} but names {len(given)} channels")
        if count > 6:
            self.fail(f"CHANNELS count must be 0 to 6, found {count}")
        joint = self.joints[self.current[1]]
        if joint.channels:
            self.fail(f"second CHANNELS line for joint {joint.name!r}")
        joint.channels = tuple(self._channel_names(given))
        return ""

    def _channel_names(self, given: list[str]) -> list[str]:
        chans: list[str] = []
        for c in given:
            canon = _CHANNEL_LOOKUP.get(c.lower())
            if canon is None:
                self.fail(f"unknown channel {c[:30]!r} (expected one of {', '.join(VALID_CHANNELS)})")
            if canon in chans:
                self.fail(f"channel {canon} listed twice")
            chans.append(canon)
        return chans


def _frames_header(lines: list[str], first_lineno: int, source: str) -> tuple[int, str, int]:
    """Parse the 'Frames:' and 'Frame Time:' lines; return (frames, frame_time_text, lines used)."""
    frames = frame_time = None
    idx = 0
    while idx < len(lines) and (frames is None or frame_time is None):
        text = lines[idx]
        lineno = first_lineno + idx
        idx += 1
        if not text.strip():
            continue
        if frames is None:
            m = _FRAMES_RE.match(text)
            if not m:
                raise BvhSyntaxError(f"expected 'Frames: <count>', found {text.strip()[:40]!r}", source=source, line=lineno)
            try:
                if not m.group(1).isdigit():
                    raise ValueError(m.group(1))
                frames = int(m.group(1))
            except ValueError:
                raise BvhSyntaxError(f"Frames count must be an integer, found {m.group(1)[:30]!r}", source=source,
                                     line=lineno) from None
            if frames <= 0:
                raise BvhDataError(f"Frames: {frames}: a motion needs at least one frame", source=source, line=lineno)
            continue
        m = _FRAME_TIME_RE.match(text)
        if not m:
            raise BvhSyntaxError(f"expected 'Frame Time: <seconds>', found {text.strip()[:40]!r}", source=source, line=lineno)
        frame_time = m.group(1)
        try:
            ft = _number(frame_time)
        except ValueError:
            raise BvhSyntaxError(f"Frame Time must be a number, found {frame_time[:30]!r}", source=source,
                                 line=lineno) from None
        if not (math.isfinite(ft) and ft > 0):
            raise BvhSyntaxError(f"Frame Time must be positive, found {frame_time[:30]!r}", source=source, line=lineno)
    used = idx
    if frames is None or frame_time is None:
        what = "'Frames:'" if frames is None else "'Frame Time:'"
        raise BvhSyntaxError(f"file ends before {what} after MOTION (truncated?)", source=source, line=first_lineno + max(len(lines) - 1, 0))
    return frames, frame_time, used


def _parse_values_arrow(block: memoryview, n_channels: int) -> np.ndarray | None:
    """Parse the MOTION rows with pyarrow's multi-threaded CSV reader (single spaces between
    values, the common layout); None when anything looks off, for the next reader to judge."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    try:
        table = pacsv.read_csv(
            pa.py_buffer(block),
            # 2 MiB blocks measured fastest on 2 cores (20 MB: 29 ms, 36 ms at 1 MiB, 44 ms at 8 MiB).
            read_options=pacsv.ReadOptions(autogenerate_column_names=True, use_threads=True, block_size=1 << 21),
            parse_options=pacsv.ParseOptions(delimiter=" ", quote_char=False, double_quote=False, escape_char=False,
                                              newlines_in_values=False, ignore_empty_lines=True),
            convert_options=pacsv.ConvertOptions(column_types={f"f{i}": pa.float64() for i in range(n_channels)}))
    except (pa.ArrowException, ValueError):
        return None
    if table.num_columns == n_channels + 1 and table.column(n_channels).null_count == table.num_rows:
        table = table.drop_columns([table.column_names[-1]])  # a space at the end of every line
    if table.num_columns != n_channels or any(c.null_count for c in table.columns):
        return None
    # Column by column into a Fortran-ordered array: contiguous writes (a row-major stack of
    # 96 columns cost 20 ms of the 50).
    values = np.empty((table.num_rows, n_channels), order="F")
    for i, column in enumerate(table.columns):
        if not pa.types.is_float64(column.type):
            return None
        values[:, i] = column.to_numpy()
    return values if np.isfinite(values).all() else None


# Below this many bytes of MOTION rows numpy's C loadtxt wins (a 160 kB Bandai Namco take:
# 0.8 ms against 1.3 ms for pyarrow, whose thread pool pays off only on larger blocks).
SMALL_BLOCK_BYTES = 2 << 20


def _parse_values_small(block: memoryview, n_channels: int) -> np.ndarray | None:
    """numpy's loadtxt: any whitespace between values, strict number syntax; None on doubt."""
    try:
        values = np.loadtxt(io.BytesIO(block), dtype=np.float64, ndmin=2, comments=None)
    except ValueError:
        return None
    if values.shape[1] != n_channels or not np.isfinite(values).all():
        return None
    return values


def _parse_values_fast(block: memoryview, n_channels: int) -> np.ndarray | None:
    """Parse the MOTION rows with numpy (small blocks) or pyarrow, else pandas' C reader (any
    whitespace); None when anything looks off."""
    import pandas as pd

    if len(block) < SMALL_BLOCK_BYTES:
        return _parse_values_small(block, n_channels)
    values = _parse_values_arrow(block, n_channels)
    if values is not None:
        return values
    block = bytes(block)
    for sep in (" ", r"\s+"):
        try:
            # QUOTE_NONE: a quoted "1.0" is not a BVH number (the exact scanner refuses it).
            df = pd.read_csv(io.BytesIO(block), sep=sep, header=None, dtype=np.float64,
                             engine="c", skip_blank_lines=True, na_filter=True, quoting=csv.QUOTE_NONE)
        except Exception:  # any parser complaint: let the exact scanner find and name it
            continue
        arr = df.to_numpy()
        if arr.ndim == 2 and arr.shape[1] == n_channels + 1 and np.isnan(arr[:, -1]).all():
            arr = arr[:, :-1]  # trailing whitespace on every line
        if arr.ndim == 2 and arr.shape[1] == n_channels and np.isfinite(arr).all():
            return np.ascontiguousarray(arr)
    return None


def _parse_values_exact(block: bytes, n_channels: int, first_lineno: int, source: str) -> np.ndarray:
    """Line-by-line scan: the reference behaviour, and the one that names the bad line."""
    rows = []
    lines = block.split(b"\n")
    last = max((i for i, raw in enumerate(lines) if raw.strip()), default=-1)
    for offset, raw in enumerate(lines):
        lineno = first_lineno + offset
        tokens = raw.split()
        if not tokens:
            continue
        if len(tokens) != n_channels:
            hint = "; the file ends here: truncated?" if offset == last and len(tokens) < n_channels else ""
            raise BvhDataError(
                f"expected {n_channels} channel values, found {len(tokens)} (row {len(rows) + 1}{hint})",
                source=source, line=lineno)
        if not all(_NUMBER_BYTES_RE.fullmatch(t) for t in tokens):
            bad = next(t for t in tokens if not _NUMBER_BYTES_RE.fullmatch(t))
            if bad.lstrip(b"+-").lower() in (b"nan", b"inf", b"infinity"):
                raise BvhDataError(
                    f"non-finite value {bad.decode('latin-1')!r} (row {len(rows) + 1}, column {tokens.index(bad) + 1})",
                    source=source, line=lineno)
            raise BvhDataError(
                f"non-numeric value {bad[:30].decode('latin-1')!r} (row {len(rows) + 1}, "
                f"column {tokens.index(bad) + 1})", source=source, line=lineno)
        row = [float(t) for t in tokens]
        if not all(math.isfinite(v) for v in row):
            col = next(i for i, v in enumerate(row) if not math.isfinite(v))
            raise BvhDataError(
                f"non-finite value {tokens[col].decode('latin-1')!r} (row {len(rows) + 1}, column {col + 1})",
                source=source, line=lineno)
        rows.append(row)
    return np.array(rows, dtype=np.float64).reshape(len(rows), n_channels)


def parse_bvh(data: bytes, source: str = "<bvh>") -> BvhFile:
    """Parse BVH bytes; see the module docstring for what is accepted and refused.

    Parameters
    ----------
    data : bytes
        The whole file.
    source : str
        A name for error messages (usually the path).
    """
    if data.startswith(_BOM):  # some Windows exporters write a UTF-8 byte-order mark
        data = data[len(_BOM):]
    if not _NON_SPACE.search(data):  # not data.strip(): that copies a 20 MB file
        raise BvhSyntaxError("empty file: expected 'HIERARCHY'", source=source, line=1)
    match = _MOTION_RE.search(data)
    head = data[: match.start()] if match else data
    text = _decode_hierarchy(head, source)
    joints, end_sites = _parse_hierarchy(text, source)
    if match is None:
        raise BvhSyntaxError("no MOTION section (file truncated?)", source=source, line=text.count("\n") + 1)
    if any(j.offset is None for j in joints):
        missing = next(j for j in joints if j.offset is None)
        raise BvhSyntaxError(f"joint {missing.name!r} has no OFFSET", source=source, line=missing.line)
    n_channels = sum(len(j.channels) for j in joints)
    motion_line = head.count(b"\n") + 1
    if n_channels == 0:
        raise UnsupportedError("no CHANNELS in the hierarchy: nothing moves", source=source, line=motion_line)
    # The header is a few short lines; find where the numeric block begins. Offsets into
    # ``data``, not slices of it: each slice of a 20 MB file is a 20 MB copy.
    rest_start = match.end()
    header_lines = []
    pos = rest_start
    while len(header_lines) < 8 and pos < len(data):
        nl = data.find(b"\n", pos)
        nl = len(data) if nl == -1 else nl
        header_lines.append(data[pos:nl])
        pos = nl + 1
        if sum(1 for h in header_lines if h.strip()) >= 3:
            break
    # header_lines[0] is the remainder of the MOTION line itself.
    decoded = [h.decode("latin-1") for h in header_lines[1:]]
    _check_binary(data[rest_start:max(pos, rest_start)], source, rest_start)
    frames, frame_time_text, used = _frames_header(decoded, motion_line + 1, source)
    block_start = rest_start + len(header_lines[0]) + 1 + sum(len(h) + 1 for h in header_lines[1:1 + used])
    first_data_line = motion_line + 1 + used
    nul = data.find(b"\x00", block_start)
    if nul != -1:
        raise NotTextError("binary data (NUL byte) in MOTION rows", source=source,
                           line=first_data_line + data.count(b"\n", block_start, nul))
    block = memoryview(data)[block_start:]
    values = _parse_values_fast(block, n_channels) if _NON_SPACE.search(data, block_start) \
        else np.zeros((0, n_channels))
    if values is None:
        values = _parse_values_exact(bytes(block), n_channels, first_data_line, source)
    if values.shape[0] != frames:
        last_line = first_data_line + bytes(block).rstrip().count(b"\n")
        if values.shape[0] < frames:
            msg = f"Frames: {frames} declared, but the file ends after {values.shape[0]} rows (truncated?)"
        else:
            msg = f"Frames: {frames} declared, but the MOTION section has {values.shape[0]} rows"
        raise BvhDataError(msg, source=source, line=last_line)
    rate, snapped = snap_frame_rate(frame_time_text)
    for j in joints:
        j.offset = np.asarray(j.offset, dtype=np.float64)
    notes = [f"frame time {frame_time_text} s snapped to {rate:g} fps"] if snapped else []
    return BvhFile(joints, end_sites, values, float(frame_time_text), rate, snapped, source, notes)


def _check_binary(chunk: bytes, source: str, base: int) -> None:
    nul = chunk.find(b"\x00")
    if nul != -1:
        raise NotTextError("binary data (NUL byte) after MOTION", source=source, offset=base + nul)


def read_bvh(path: str | os.PathLike) -> BvhFile:
    """Read and parse a BVH file from disk."""
    with open(path, "rb") as f:
        return parse_bvh(f.read(), source=os.fspath(path))


def _format_number(value: float, precision: int | None) -> str:
    if precision is None:
        return repr(float(value))
    return f"{value:.{precision}f}"


def format_bvh(bvh: BvhFile, precision: int | None = 6) -> bytes:
    """BVH text (LF line ends, tab indentation) of a :class:`BvhFile`.

    ``precision`` is the number of decimals of channel values and offsets; ``None`` writes
    the shortest text that reads back to the same float64 (lossless, larger files).
    """
    out: list[str] = ["HIERARCHY"]
    children: dict[int, list] = {}
    for idx, j in enumerate(bvh.joints):
        children.setdefault(j.parent, []).append(("joint", idx))
    for parent, offset in bvh.end_sites:
        children.setdefault(parent, []).append(("end", offset))

    # An explicit stack, not recursion: skeletons thousands of joints deep parse, so they
    # must write too. Entries: (action, joint index or end-site offset, depth).
    for root in [i for i, j in enumerate(bvh.joints) if j.parent < 0]:
        stack: list[tuple] = [("open", root, 0)]
        while stack:
            action, item, depth = stack.pop()
            pad = "\t" * depth
            if action == "close":
                out.append(pad + "}")
            elif action == "end":
                out.append(f"{pad}End Site")
                out.append(pad + "{")
                out.append(f"{pad}\tOFFSET " + " ".join(_format_number(v, precision) for v in item))
                out.append(pad + "}")
            else:
                j = bvh.joints[item]
                out.append(f"{pad}{'ROOT' if j.parent < 0 else 'JOINT'} {j.name}")
                out.append(pad + "{")
                out.append(f"{pad}\tOFFSET " + " ".join(_format_number(v, precision) for v in j.offset))
                out.append(f"{pad}\tCHANNELS {len(j.channels)}" + "".join(f" {c}" for c in j.channels))
                stack.append(("close", item, depth))
                stack.extend((("open" if kind == "joint" else "end"), child, depth + 1)
                             for kind, child in reversed(children.get(item, [])))
    out.append("MOTION")
    out.append(f"Frames: {bvh.n_frames}")
    frame_time = 1.0 / bvh.frame_rate if bvh.frame_rate_snapped else bvh.frame_time
    out.append(f"Frame Time: {frame_time:.10g}")
    header = "\n".join(out) + "\n"
    if precision is None:
        rows = "\n".join(" ".join(repr(float(v)) for v in row) for row in bvh.values)
    else:
        row_fmt = " ".join([f"%.{precision}f"] * bvh.values.shape[1])
        rows = "\n".join(row_fmt % tuple(row) for row in bvh.values)
    return (header + rows + "\n").encode("utf-8")


def write_bvh(bvh: BvhFile, path: str | os.PathLike, precision: int | None = 6) -> None:
    """Write a :class:`BvhFile` to ``path`` (via a temporary file, renamed into place)."""
    data = format_bvh(bvh, precision)
    tmp = f"{os.fspath(path)}.tmp{os.getpid()}"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def bvh_to_motion(bvh: BvhFile, units: str = "auto") -> Motion:
    """Convert a :class:`BvhFile` to the canonical :class:`Motion` (metres, quaternions).

    Parameters
    ----------
    bvh : BvhFile
    units : str
        Length unit of the file: ``auto`` (by known source, see :mod:`ingest.skeletons`),
        ``m``, ``cm``, ``mm``, ``inch`` or ``cmu``.
    """
    names = [j.name for j in bvh.joints]
    unit, why = resolve_units(units, names)
    scale = unit_scale(unit)
    skeleton = Skeleton(
        names=tuple(names),
        parents=np.array([j.parent for j in bvh.joints]),
        offsets=np.stack([j.offset for j in bvh.joints]) * scale,
        channels=tuple(j.channels for j in bvh.joints),
        end_sites=tuple(EndSite(p, np.asarray(o, dtype=np.float64) * scale) for p, o in bvh.end_sites),
    )
    f, n = bvh.n_frames, skeleton.n_joints
    translations = np.broadcast_to(skeleton.offsets, (f, n, 3)).copy()
    rotations = np.zeros((f, n, 4))
    rotations[..., 3] = 1.0
    by_order: dict[str, list[tuple[int, list[int]]]] = {}
    col = 0
    for k, joint in enumerate(bvh.joints):
        rot_cols = []
        for c in joint.channels:
            if c in POSITION_CHANNELS:
                translations[:, k, "XYZ".index(c[0])] = bvh.values[:, col] * scale
            else:
                rot_cols.append(col)
            col += 1
        order = skeleton.rotation_order(k)
        if order:
            by_order.setdefault(order, []).append((k, rot_cols))
    # quaternion.from_euler equals Rotation.from_euler(order, ..., degrees=True), ~50x faster
    # here; each joint is made hemisphere-continuous while its (F, 4) block is in cache.
    for order, items in by_order.items():
        for k, cols in items:
            rotations[:, k] = continuous_quaternions(quaternion.from_euler(order, bvh.values[:, cols]))
    metadata = {
        "source": bvh.source,
        "units": unit,
        "units_reason": why,
        "metres_per_unit": scale,
        "frame_time": bvh.frame_time,
        "frame_rate": bvh.frame_rate,
        "frame_rate_snapped": bvh.frame_rate_snapped,
        "steps": [f"read BVH ({f} frames, {bvh.n_channels} channels)",
                  f"units {unit} ({why}) -> metres x{scale:g}",
                  "Euler channels -> unit quaternions (hemisphere-continuous)",
                  *bvh.notes],
    }
    family = detect_family(names)
    if family is not None:
        metadata["skeleton_family"] = family.name
    return Motion(skeleton, rotations, translations, bvh.frame_rate, metadata)


def motion_to_bvh(motion: Motion, units: str | None = None) -> BvhFile:
    """Convert a :class:`Motion` to a :class:`BvhFile` in ``units``.

    ``units`` defaults to the unit ``--units auto`` assumes for these joint names (a known
    source's unit, else centimetres), so every BVH pdbv writes reads back at its own scale
    (a captured motion written in metres was read back 100 times too small).
    Joints keep their channel lists; a joint without any (a fixed joint, or a skeleton not
    read from BVH) gets ``Zrotation Xrotation Yrotation``, and roots also get positions.
    Euler angles are unwrapped over time, so curves have no 360-degree jumps.
    """
    unit = units or resolve_units("auto", motion.skeleton.names)[0]
    scale = unit_scale(unit)
    sk = motion.skeleton
    joints, columns = [], []
    for k, name in enumerate(sk.names):
        channels = sk.channels[k]
        if not channels:
            channels = (POSITION_CHANNELS if sk.parents[k] < 0 else ()) + ("Zrotation", "Xrotation", "Yrotation")
        order = "".join(c[0] for c in channels if c in ROTATION_CHANNELS)
        if 0 < len(order) < 3:
            # A hinge (one rotation channel) may have turned about other axes after tracking
            # or retargeting: write all three, keeping the original axes first.
            order += "".join(a for a in "ZXY" if a not in order)
            channels = tuple(c for c in channels if c in POSITION_CHANNELS) + tuple(f"{a}rotation" for a in order)
        euler = motion.euler_degrees(k, order) if order else None
        for c in channels:
            if c in POSITION_CHANNELS:
                columns.append(motion.translations[:, k, "XYZ".index(c[0])] / scale)
            else:
                columns.append(euler[:, order.index(c[0])])
        joints.append(BvhJoint(name, int(sk.parents[k]), sk.offsets[k] / scale, tuple(channels)))
    values = np.stack(columns, axis=1) if columns else np.zeros((motion.n_frames, 0))
    rate = float(motion.frame_rate)
    return BvhFile(
        joints=joints,
        end_sites=[(e.parent, e.offset / scale) for e in sk.end_sites],
        values=values,
        frame_time=1.0 / rate,
        frame_rate=rate,
        frame_rate_snapped=True,
        source=str(motion.metadata.get("source", "<motion>")),
    )


def load_bvh(path: str | os.PathLike, units: str = "auto") -> Motion:
    """Read a BVH file straight into a :class:`Motion`."""
    return bvh_to_motion(read_bvh(path), units=units)
