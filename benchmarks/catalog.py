"""Catalog throughput and latency over 10,000 small artifacts, against bare sqlite3 + files.

Measures, in one run on the same machine and disk:
- puts per second (object write with fsync + rename, one SQLite transaction each) against
  a bare baseline (the same file write, one plain sqlite3 INSERT in autocommit);
- get latency (resolve a reference, read the bytes);
- ls latency (latest versions of a dataset, filtered by metadata) and SQL query latency
  (DuckDB over the artifacts view) with 10,000 artifacts present, against the same
  question asked of bare sqlite3.

    python benchmarks/catalog.py [--n 10000]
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
from _common import print_table  # noqa: E402

from catalog import Catalog, sha256_bytes  # noqa: E402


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=10000)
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


if __name__ == "__main__":
    main()
