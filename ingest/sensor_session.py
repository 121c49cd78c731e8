"""Body-worn sensor sessions on disk: pairwise readings as one Parquet file.

A session is the readings of N motes over T frames: ``readings[t, i, j]``, the distance in
metres that mote j's reception of mote i reads as, NaN where j did not hear i. On disk it is
long-form, one row per frame and ordered pair, so DuckDB and any Parquet reader can query it:

============  =======  ===========================================================
column        type     meaning
============  =======  ===========================================================
``frame``     int32    0 .. T-1
``sender``    int16    the mote heard (0 .. N-1)
``receiver``  int16    the mote that heard it
``distance``  float32  metres; null where the pair was not heard
============  =======  ===========================================================

The schema's metadata key ``pdbv.sensor_session`` holds JSON: ``format`` (``1``), ``sensors``
(the N names, in index order) and ``frame_rate`` (Hz). For a session simulated from a motion
the key ``pdbv.sensor_session.truth`` holds the motes' true positions as JSON, (T, N, 3)
metres, apart so that a reader that does not want them does not parse them (a ``truth``
inside the first key, as the first files had it, is read too).

Reading validates everything a file could get wrong and names the file and the row.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from .errors import IngestError

META_KEY = b"pdbv.sensor_session"
TRUTH_KEY = b"pdbv.sensor_session.truth"
FORMAT = 1
# A session of more motes than this is not a body; a hostile header must not allocate T*N*N.
MAX_SENSORS = 1024


class SensorSessionError(IngestError):
    """A sensor-session Parquet file that is unusable."""


@dataclass
class SensorSession:
    """Readings (T, N, N) metres with NaN where not heard, the motes' names, the frame rate,
    and, for a simulated session, the true positions (T, N, 3)."""

    readings: np.ndarray
    sensors: list[str]
    frame_rate: float
    truth: np.ndarray | None = None

    @property
    def lost_share(self) -> float:
        """The share of the readings (ordered pairs of distinct motes, every frame) lost."""
        t, n = self.readings.shape[:2]
        off = ~np.eye(n, dtype=bool)
        return float(np.isnan(self.readings[:, off]).mean()) if t and n > 1 else 0.0


def sensor_session_table(session: SensorSession) -> pa.Table:
    """The session as its on-disk table (see the module docstring)."""
    R = np.asarray(session.readings, dtype=np.float64)
    if R.ndim != 3 or R.shape[1] != R.shape[2] or R.shape[1] != len(session.sensors):
        raise SensorSessionError(f"readings of shape {R.shape} for {len(session.sensors)} sensors")
    t, n = R.shape[0], R.shape[1]
    frame, sender, receiver = np.meshgrid(np.arange(t), np.arange(n), np.arange(n), indexing="ij")
    off = sender != receiver
    values = R[off]
    meta = {"format": FORMAT, "sensors": list(session.sensors), "frame_rate": float(session.frame_rate)}
    schema_meta = {META_KEY: json.dumps(meta).encode()}
    if session.truth is not None:
        truth = np.asarray(session.truth, dtype=np.float64)
        if truth.shape != (t, n, 3):
            raise SensorSessionError(f"truth of shape {truth.shape}, expected {(t, n, 3)}")
        schema_meta[TRUTH_KEY] = json.dumps(np.round(truth, 6).tolist()).encode()
    table = pa.table({
        "frame": pa.array(frame[off], pa.int32()),
        "sender": pa.array(sender[off], pa.int16()),
        "receiver": pa.array(receiver[off], pa.int16()),
        "distance": pa.array(values.astype(np.float32), pa.float32(), mask=np.isnan(values)),
    })
    return table.replace_schema_metadata(schema_meta)


def write_sensor_session(session: SensorSession, path: str | os.PathLike) -> None:
    """Write ``session`` to a Parquet file at ``path``."""
    import pyarrow.parquet as pq

    pq.write_table(sensor_session_table(session), str(path))


def read_sensor_session(path: str | os.PathLike) -> SensorSession:
    """Read and validate a sensor session. Raises :class:`SensorSessionError` naming the file
    (and the row, 1-based, where one is at fault)."""
    import pyarrow.parquet as pq

    source = str(path)
    try:
        table = pq.read_table(source)
    except (OSError, pa.ArrowException) as exc:
        raise SensorSessionError(f"not a readable Parquet file ({exc})", source=source) from None
    return sensor_session_from_table(table, source)


def sensor_session_from_table(table: pa.Table, source: str = "<table>", frames: tuple[int, int] | None = None,
                              with_truth: bool = True) -> SensorSession:
    """:func:`read_sensor_session` from a table already read; with ``frames`` ``(start, stop)``
    only those frames (renumbered from 0), each of which must have readings; without
    ``with_truth`` the true positions are neither parsed nor returned."""
    import pyarrow.compute as pc

    sensors, rate, meta = _session_meta(table, source)
    n = len(sensors)
    start = 0
    if frames is not None:
        start, stop = int(frames[0]), int(frames[1])
        if not 0 <= start < stop:
            raise SensorSessionError(f"frames {start}-{stop}: an empty or negative range", source=source)
        if "frame" in table.column_names and pa.types.is_integer(table.schema.field("frame").type):
            column = table.column("frame")
            table = table.filter(pc.and_(pc.greater_equal(column, start), pc.less(column, stop)))
            table = table.set_column(table.column_names.index("frame"), "frame",
                                     pc.cast(pc.subtract(table.column("frame"), start), pa.int32()))
    frame, sender, receiver, distance = _rows(table, n, source)
    n_frames = int(frame.max()) + 1 if frames is None else stop - start
    if n_frames * n * n > 2_000_000_000:
        raise SensorSessionError(f"{n_frames} frames of {n} sensors: too large to hold", source=source)
    flat = (frame * n + sender) * n + receiver
    if (np.bincount(flat, minlength=n_frames * n * n) > 1).any():
        # Only now find which row repeats an earlier one (sorting is the slow part).
        _, first, inverse = np.unique(flat, return_index=True, return_inverse=True)
        dup = int(np.flatnonzero(first[inverse] != np.arange(len(flat)))[0])
        raise SensorSessionError(f"row {dup + 1}: frame {frame[dup]}, {sender[dup]} -> {receiver[dup]} read twice",
                                 source=source)
    readings = np.full((n_frames, n, n), np.nan)
    readings[frame, sender, receiver] = distance
    heard = np.zeros(n_frames, dtype=bool)
    heard[frame] = True
    if not heard.all():
        raise SensorSessionError(f"frame {int(np.flatnonzero(~heard)[0])} has no readings (frames run 0 to "
                                 f"{n_frames - 1})", source=source)
    truth = _truth_json(table, meta, source) if with_truth else None
    if truth is not None and frames is not None:
        truth = truth[start:stop] if isinstance(truth, list) else truth
    return SensorSession(readings, sensors, rate, _truth(truth, (n_frames, n, 3), source))


def sensor_session_header(table: pa.Table, source: str = "<table>",
                          with_truth: bool = False) -> tuple[list[str], float, np.ndarray | None]:
    """A session's mote names, frame rate and (``with_truth``) true positions (T, N, 3),
    without reading its readings."""
    import pyarrow.compute as pc

    sensors, rate, meta = _session_meta(table, source)
    truth = _truth_json(table, meta, source) if with_truth else None
    if truth is None:
        return sensors, rate, None
    if "frame" not in table.column_names or table.num_rows == 0:
        raise SensorSessionError("no readings", source=source)
    n_frames = int(pc.max(table.column("frame")).as_py()) + 1
    return sensors, rate, _truth(truth, (n_frames, len(sensors), 3), source)


def _session_meta(table: pa.Table, source: str) -> tuple[list[str], float, dict]:
    meta_raw = (table.schema.metadata or {}).get(META_KEY)
    if meta_raw is None:
        raise SensorSessionError(f"no {META_KEY.decode()!r} metadata: not a pdbv sensor session", source=source)
    try:
        meta = json.loads(meta_raw)
    except ValueError:
        raise SensorSessionError("the session metadata is not JSON", source=source) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else "?"
        raise SensorSessionError(f"session format {found!r}; this pdbv reads format {FORMAT}", source=source)
    sensors = meta.get("sensors")
    if not isinstance(sensors, list) or not all(isinstance(x, str) for x in sensors) \
            or not 3 <= len(sensors) <= MAX_SENSORS:
        raise SensorSessionError(f"'sensors' must list 3 to {MAX_SENSORS} names", source=source)
    rate = meta.get("frame_rate")
    if not isinstance(rate, (int, float)) or not np.isfinite(rate) or rate <= 0:
        raise SensorSessionError(f"frame_rate {rate!r}: a positive number of frames per second", source=source)
    return list(sensors), float(rate), meta


def _rows(table: pa.Table, n: int, source: str) -> tuple[np.ndarray, ...]:
    """The four columns, checked: types, no nulls but in ``distance``, motes in range."""
    expected = {"frame": pa.int32(), "sender": pa.int16(), "receiver": pa.int16(), "distance": pa.float32()}
    for name, kind in expected.items():
        if name not in table.column_names:
            raise SensorSessionError(f"no column {name!r} (columns: {', '.join(table.column_names)})", source=source)
        if table.schema.field(name).type != kind:
            raise SensorSessionError(f"column {name!r} is {table.schema.field(name).type}, expected {kind}",
                                     source=source)
    if table.num_rows == 0:
        raise SensorSessionError("no readings", source=source)
    out = []
    for name in ("frame", "sender", "receiver"):
        col = table.column(name)
        if col.null_count:
            row = int(np.flatnonzero(np.asarray(col.is_null()))[0]) + 1
            raise SensorSessionError(f"row {row}: {name} is null", source=source)
        out.append(np.asarray(col).astype(np.int64))
    frame, sender, receiver = out
    for name, values, low, high in (("frame", frame, 0, None), ("sender", sender, 0, n), ("receiver", receiver, 0, n)):
        bad = np.flatnonzero((values < low) | ((values >= high) if high is not None else False))
        if len(bad):
            what = f"is not one of the {n} sensors" if high is not None else "is negative"
            raise SensorSessionError(f"row {bad[0] + 1}: {name} {values[bad[0]]} {what}", source=source)
    same = np.flatnonzero(sender == receiver)
    if len(same):
        raise SensorSessionError(f"row {same[0] + 1}: a mote reading itself", source=source)
    distance = table.column("distance").to_numpy(zero_copy_only=False).astype(np.float64)
    bad = np.flatnonzero((np.isfinite(distance) & (distance < 0)) | np.isinf(distance))
    if len(bad):
        raise SensorSessionError(f"row {bad[0] + 1}: distance {distance[bad[0]]} (metres, at least 0, or null)",
                                 source=source)
    return frame, sender, receiver, distance


def _truth_json(table: pa.Table, meta: dict, source: str):
    raw = (table.schema.metadata or {}).get(TRUTH_KEY)
    if raw is None:
        return meta.get("truth")
    try:
        return json.loads(raw)
    except ValueError:
        raise SensorSessionError(f"the {TRUTH_KEY.decode()!r} metadata is not JSON", source=source) from None


def _truth(truth, shape: tuple, source: str) -> np.ndarray | None:
    if truth is None:
        return None
    try:
        truth = np.asarray(truth, dtype=np.float64)
    except (TypeError, ValueError):
        raise SensorSessionError("'truth' is not an array of numbers", source=source) from None
    if truth.shape != shape or not np.isfinite(truth).all():
        raise SensorSessionError(f"'truth' of shape {truth.shape}, expected {shape} finite values", source=source)
    return truth
