"""The ``motion`` artifact format: a Motion as one Arrow table (stored as Parquet).

One row per frame. Columns:

- ``frame`` (int32) and ``time`` (float64, seconds);
- ``<joint>.tx``, ``<joint>.ty``, ``<joint>.tz`` (float64, metres) for each joint whose
  source had position channels (the others sit at their skeleton offset);
- ``<joint>.qx``, ``.qy``, ``.qz``, ``.qw`` (float64) for every joint: the local rotation as
  a unit quaternion, hemisphere-continuous over frames.

Schema metadata key ``pdbv.motion`` holds JSON: ``format`` (``pdbv.motion/1``), the
skeleton (``names``, ``parents``, ``offsets`` in metres, ``channels`` as read, ``end_sites``),
``frame_rate`` and the motion's metadata (source digest, units, every normalization step).
DuckDB and pandas read the file with no pdbv code (``SELECT "Hips.tx" FROM 'x.parquet'``).
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa

from .errors import MotionError
from .motion import EndSite, Motion, Skeleton

FORMAT = "pdbv.motion/1"
METADATA_KEY = b"pdbv.motion"


def skeleton_to_dict(sk: Skeleton) -> dict:
    return {
        "names": list(sk.names),
        "parents": sk.parents.tolist(),
        "offsets": sk.offsets.tolist(),
        "channels": [list(c) for c in sk.channels],
        "end_sites": [[int(e.parent), e.offset.tolist()] for e in sk.end_sites],
    }


def skeleton_from_dict(d: dict) -> Skeleton:
    return Skeleton(
        names=tuple(d["names"]),
        parents=np.array(d["parents"], dtype=np.int64),
        offsets=np.array(d["offsets"], dtype=np.float64).reshape(-1, 3),
        channels=tuple(tuple(c) for c in d["channels"]),
        end_sites=tuple(EndSite(int(p), np.array(o, dtype=np.float64)) for p, o in d["end_sites"]),
    )


def motion_to_table(motion: Motion) -> pa.Table:
    """The Arrow table of a Motion (see the module docstring for the layout)."""
    sk = motion.skeleton
    columns: dict[str, np.ndarray] = {
        "frame": np.arange(motion.n_frames, dtype=np.int32),
        "time": motion.times,
    }
    moving = sk.has_position_channels()
    for k, name in enumerate(sk.names):
        if moving[k]:
            for a, axis in enumerate("xyz"):
                columns[f"{name}.t{axis}"] = motion.translations[:, k, a]
    for k, name in enumerate(sk.names):
        for a, axis in enumerate("xyzw"):
            columns[f"{name}.q{axis}"] = motion.rotations[:, k, a]
    meta = {
        "format": FORMAT,
        "skeleton": skeleton_to_dict(sk),
        "frame_rate": float(motion.frame_rate),
        "metadata": motion.metadata,
    }
    table = pa.table(columns)
    return table.replace_schema_metadata({METADATA_KEY: json.dumps(meta).encode()})


def table_to_motion(table: pa.Table) -> Motion:
    """Rebuild a Motion from a table written by :func:`motion_to_table`."""
    raw = (table.schema.metadata or {}).get(METADATA_KEY)
    if raw is None:
        raise MotionError("not a pdbv motion table: no 'pdbv.motion' schema metadata")
    meta = json.loads(raw)
    if meta.get("format") != FORMAT:
        raise MotionError(f"unsupported motion format {meta.get('format')!r} (expected {FORMAT})")
    sk = skeleton_from_dict(meta["skeleton"])
    f = table.num_rows
    rotations = np.empty((f, sk.n_joints, 4))
    translations = np.broadcast_to(sk.offsets, (f, sk.n_joints, 3)).copy()
    moving = sk.has_position_channels()
    try:
        for k, name in enumerate(sk.names):
            for a, axis in enumerate("xyzw"):
                rotations[:, k, a] = table.column(f"{name}.q{axis}").to_numpy()
            if moving[k]:
                for a, axis in enumerate("xyz"):
                    translations[:, k, a] = table.column(f"{name}.t{axis}").to_numpy()
    except KeyError as exc:
        raise MotionError(f"motion table lacks column {exc}") from None
    return Motion(sk, rotations, translations, float(meta["frame_rate"]), meta.get("metadata", {}))
