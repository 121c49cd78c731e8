"""Catalog throughput and latency over 10,000 small artifacts, against bare sqlite3 + files.

Measures, in one run on the same machine and disk:
- puts per second (object write with fsync + rename, one SQLite transaction each) against
  a bare baseline (the same file write, one plain sqlite3 INSERT in autocommit);
- get latency (resolve a reference, read the bytes);
- ls latency (latest versions of a dataset, filtered by metadata) and SQL query latency
  (DuckDB over the artifacts view) with 10,000 artifacts present, against the same
  question asked of bare sqlite3;
- the cost of verified reads (every read re-hashes the object, sha256): get latency with
  and without the check, and a ~20 MB motion table read through the catalog against
  pyarrow reading the same Parquet file directly (no check).

The motion comes from the largest BVH under ``--data`` (default: the bundled samples),
normalized and its frames repeated to about 20 MB of Parquet.

    python benchmarks/catalog.py [--n 10000] [--data DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import os
import random
import sqlite3
import statistics
import sys
import tempfile
import time
import uuid
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from _common import add_data_and_json_arguments, print_table, write_json  # noqa: E402

from pdbv.catalog import Catalog, sha256_bytes  # noqa: E402

MOTION_MB = 20.0


def bare_puts(root: Path, payloads: list[bytes]) -> float:
    (root / "objects").mkdir(parents=True)
    db = sqlite3.connect(root / "bare.sqlite", isolation_level=None)
    db.execute("PRAGMA journal_mode=WAL")
    db.execute("PRAGMA synchronous=NORMAL")
    db.execute("CREATE TABLE a (id INTEGER PRIMARY KEY, name TEXT, digest TEXT, label TEXT)")
    t0 = time.perf_counter()
    for i, data in enumerate(payloads):
        digest = sha256_bytes(data)
        tmp = root / "objects" / uuid.uuid4().hex
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, root / "objects" / digest)
        db.execute("INSERT INTO a (name, digest, label) VALUES (?, ?, ?)", (f"clip{i}", digest, f"l{i % 10}"))
    return time.perf_counter() - t0


def ms(values: list[float]) -> str:
    return f"{statistics.median(values) * 1000:.2f}"


def motion_table(data_dir: str | None):
    """A ~20 MB Parquet motion: the largest BVH of the folder, normalized, frames repeated."""
    import pyarrow as pa

    from pdbv.catalog import table_to_parquet_bytes
    from pdbv.ingest import load_bvh, motion_to_table
    from pdbv.ingest.samples import sample_paths

    files = sorted(Path(data_dir).rglob("*.bvh")) if data_dir else [Path(p) for p in sample_paths()]
    if not files:
        raise SystemExit(f"no .bvh files under {data_dir}")
    source = max(files, key=lambda p: p.stat().st_size)
    one = motion_to_table(load_bvh(source))
    size = len(table_to_parquet_bytes(one))
    repeats = max(1, round(MOTION_MB * 1e6 / size))
    # Each copy's float columns scaled by (1 + k * 1e-7): the values stay motion-like, but
    # Parquet's dictionary and zstd cannot fold the copies into one.
    import pyarrow.compute as pc

    copies = []
    for k in range(repeats):
        columns = [pc.multiply(c, 1.0 + k * 1e-7) if pa.types.is_floating(c.type) else c for c in one.columns]
        copies.append(pa.table(columns, names=one.column_names))
    table = pa.concat_tables(copies).replace_schema_metadata(one.schema.metadata)
    return source, table


def verified_read_costs(cat: Catalog, data_dir: str | None, refs: list[str]) -> dict:
    """Get latency with and without the digest check; a 20 MB motion via the catalog vs pyarrow."""
    import pyarrow.parquet as pq

    unchecked = []
    for ref in refs:
        t = time.perf_counter()
        cat.objects.get_bytes(cat.get(ref).digest, verify=False)
        unchecked.append(time.perf_counter() - t)
    source, table = motion_table(data_dir)
    art = cat.put_table("bench", "big.motion", table, kind="motion")
    path = cat.location(art)
    ours, peer = [], []
    for _ in range(7):
        t = time.perf_counter()
        ours_rows = cat.read_table(art).num_rows
        ours.append(time.perf_counter() - t)
        t = time.perf_counter()
        peer_rows = pq.read_table(path).num_rows
        peer.append(time.perf_counter() - t)
    assert ours_rows == peer_rows == table.num_rows
    t = time.perf_counter()
    sha256_bytes(Path(path).read_bytes())
    hash_s = time.perf_counter() - t
    return dict(source=str(source), motion_bytes=art.size, motion_rows=table.num_rows, get_unchecked=unchecked,
                motion_read_ours=ours, motion_read_pyarrow=peer, sha256_seconds=hash_s)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=10000)
    add_data_and_json_arguments(parser, "Folder whose largest .bvh becomes the ~20 MB motion read "
                                        "(default: the bundled samples).")
    args = parser.parse_args()
    rng = random.Random(0)
    payloads = [f"{i}:{rng.random()}".encode() * 8 for i in range(args.n)]
    with tempfile.TemporaryDirectory(dir=os.environ.get("PDBV_BENCH_DIR")) as tmp:
        cat = Catalog(Path(tmp) / "cat")
        t0 = time.perf_counter()
        for i, data in enumerate(payloads):
            cat.put_bytes("bench", f"clip{i}", data, kind="blob", metadata={"label": f"l{i % 10}"})
        ours_put = time.perf_counter() - t0
        bare_put = bare_puts(Path(tmp) / "bare", payloads)

        refs = [f"bench/clip{rng.randrange(args.n)}" for _ in range(300)]
        get_times = []
        for ref in refs:
            t = time.perf_counter()
            cat.get_bytes(ref)
            get_times.append(time.perf_counter() - t)
        ls_times, ls_filtered, query_times, bare_times = [], [], [], []
        bare = sqlite3.connect(Path(tmp) / "bare" / "bare.sqlite")
        for _ in range(15):
            t = time.perf_counter()
            n_all = len(cat.ls("bench"))
            ls_times.append(time.perf_counter() - t)
            t = time.perf_counter()
            n_l3 = len(cat.ls("bench", where={"label": "l3"}))
            ls_filtered.append(time.perf_counter() - t)
            t = time.perf_counter()
            rows = cat.sql("SELECT metadata->>'label' AS label, count(*) AS n FROM artifacts "
                           "WHERE dataset = 'bench' AND latest GROUP BY 1").num_rows
            query_times.append(time.perf_counter() - t)
            t = time.perf_counter()
            bare.execute("SELECT label, count(*) FROM a GROUP BY label").fetchall()
            bare_times.append(time.perf_counter() - t)
        assert n_all == args.n and n_l3 == args.n // 10 and rows == 10
        reads = verified_read_costs(cat, args.data, refs)
        ok = cat.verify().ok
    n = args.n
    print(f"{n} artifacts of ~{len(payloads[0])} bytes; verify ok: {ok}")
    print_table("catalog (median latencies)", ["measure", "pdbv", "bare sqlite3 + files", "ratio"], [
        ["puts per second", f"{n / ours_put:.0f}", f"{n / bare_put:.0f}", f"{bare_put / ours_put:.2f}"],
        ["get latency (ms)", ms(get_times), "-", "-"],
        ["ls all latest (ms)", ms(ls_times), "-", "-"],
        ["ls label=l3 (ms)", ms(ls_filtered), "-", "-"],
        ["SQL group-by over artifacts (ms)", ms(query_times), ms(bare_times),
         f"{statistics.median(query_times) / statistics.median(bare_times):.1f}"],
    ])
    mb = reads["motion_bytes"] / 1e6
    ours_s, peer_s = statistics.median(reads["motion_read_ours"]), statistics.median(reads["motion_read_pyarrow"])
    print_table(f"verified reads (every read re-hashes; motion: {mb:.1f} MB of Parquet, {reads['motion_rows']} "
                f"frames, from {Path(reads['source']).name})",
                ["measure", "pdbv (checked)", "unchecked", "ratio"], [
        ["get latency (ms)", ms(get_times), ms(reads["get_unchecked"]),
         f"{statistics.median(get_times) / statistics.median(reads['get_unchecked']):.2f}"],
        [f"{mb:.0f} MB motion read (ms; unchecked = pyarrow read_table)", f"{ours_s * 1000:.1f}",
         f"{peer_s * 1000:.1f}", f"{ours_s / peer_s:.2f}"],
        ["of which sha256 (ms)", f"{reads['sha256_seconds'] * 1000:.1f}", "-", "-"],
    ])
    write_json(args.json, dict(
        artifacts=n, puts_per_s=n / ours_put, bare_puts_per_s=n / bare_put,
        get_ms=statistics.median(get_times) * 1000, get_unchecked_ms=statistics.median(reads["get_unchecked"]) * 1000,
        ls_all_ms=statistics.median(ls_times) * 1000, ls_filtered_ms=statistics.median(ls_filtered) * 1000,
        sql_ms=statistics.median(query_times) * 1000, bare_sql_ms=statistics.median(bare_times) * 1000,
        motion_mb=mb, motion_read_ms=ours_s * 1000, motion_read_pyarrow_ms=peer_s * 1000,
        sha256_ms=reads["sha256_seconds"] * 1000, verify_ok=ok, motion_source=reads["source"]))


if __name__ == "__main__":
    main()
