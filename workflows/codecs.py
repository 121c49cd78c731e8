"""Artifact kinds as bytes: how stage outputs are stored and stage inputs are read back.

Every kind is stored in a format other tools read (Parquet, JSON, PNG, the source bytes);
nothing is pickled.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from pdbv.catalog import OCTET, PARQUET, table_to_parquet_bytes

from .errors import ArtifactDecodeError, WorkflowError


@dataclass(frozen=True)
class Codec:
    media_type: str
    encode: Callable[[Any], bytes]
    decode: Callable[[bytes], Any]


def _parquet_decode(data: bytes) -> pa.Table:
    # A native buffer, not io.BytesIO: pyarrow's threads holding a Python file object at
    # interpreter exit abort the process.
    return pq.read_table(pa.BufferReader(data))


def _motion_encode(motion) -> bytes:
    from pdbv.ingest import motion_to_table

    return table_to_parquet_bytes(motion_to_table(motion))


def _motion_decode(data: bytes):
    from pdbv.ingest import table_to_motion

    return table_to_motion(_parquet_decode(data))


def _json_encode(value) -> bytes:
    return json.dumps(value, sort_keys=True, indent=1, allow_nan=False).encode()


def _npz_encode(arrays: dict) -> bytes:
    import numpy as np

    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()


def _npz_decode(data: bytes) -> dict:
    import numpy as np

    # allow_pickle=False: object arrays are refused, so loading can never run code.
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


def _identity(data: bytes) -> bytes:
    return bytes(data)


_TABLE = Codec(PARQUET, table_to_parquet_bytes, _parquet_decode)
CODECS: dict[str, Codec] = {
    "bvh": Codec("text/plain; format=bvh", _identity, _identity),
    "deepmimic": Codec("application/json; format=deepmimic", _identity, _identity),
    "seg": Codec("text/plain; format=seg", _identity, _identity),
    "motion": Codec(PARQUET, _motion_encode, _motion_decode),
    "features": _TABLE,
    "table": _TABLE,
    "segments": _TABLE,
    "embedding": _TABLE,
    "groups": _TABLE,
    "vocabulary": _TABLE,
    # A motion table with a per-frame `primitive` column; read back as a Motion.
    "synthesis": Codec(PARQUET, table_to_parquet_bytes, _motion_decode),
    "array": Codec("application/x-npz", _npz_encode, _npz_decode),
    "json": Codec("application/json", _json_encode, json.loads),
    "report": Codec("image/png", _identity, _identity),
    "blob": Codec(OCTET, _identity, _identity),
    "mcap": Codec("application/x-mcap", _identity, _identity),
    "capture-session": Codec("application/x-mcap; profile=pdbv.session", _identity, _identity),
    # The file as ingested (ingest.sensor_session); its validated table is the `readings` output.
    "sensor-session": Codec("application/vnd.apache.parquet; profile=pdbv.sensor_session", _identity, _identity),
    # A sensor session's readings as validated or simulated (the table of ingest.sensor_session).
    "sensor-readings": _TABLE,
    # Occupancy per frame, bit-packed, with its grid (capture.carving.VolumeSequence).
    "volume-sequence": Codec("application/x-npz", _npz_encode, _npz_decode),
    "rollout": _TABLE,
    "skeleton-curves": _TABLE,
}


def codec(kind: str) -> Codec:
    try:
        found = CODECS[kind]
    except KeyError:
        raise WorkflowError(f"no codec for artifact kind {kind!r} (known: {', '.join(CODECS)})") from None
    return Codec(found.media_type, found.encode, _typed_decode(kind, found.decode))


def _typed_decode(kind: str, decode: Callable[[bytes], Any]) -> Callable[[bytes], Any]:
    """Decode failures of any library (numpy's "allow_pickle=False", pyarrow, json) as one
    typed error naming the kind; errors of our own packages pass through as they are."""
    from pdbv.ingest import IngestError

    def run(data: bytes) -> Any:
        try:
            return decode(data)
        except (IngestError, WorkflowError):
            raise
        except (ValueError, OSError, KeyError, EOFError, pa.ArrowException, __import__("zipfile").BadZipFile) as exc:
            raise ArtifactDecodeError(f"not a readable {kind} artifact: {type(exc).__name__}: "
                                      f"{str(exc)[:300]}") from None

    return run
