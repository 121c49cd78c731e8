"""Concurrent writers and writers killed at random points (real processes, real SQLite)."""

from __future__ import annotations

import multiprocessing as mp
import os
import random
import signal
import subprocess
import sys
import textwrap
import time

from pdbv.catalog import Catalog

WRITERS = 8
PUTS = 50


def _writer(root: str, worker: int, puts: int) -> None:
    cat = Catalog(root)
    for i in range(puts):
        cat.put_bytes("ds", "shared", f"{worker}-{i}".encode(), kind="blob", metadata={"w": worker, "i": i})
        cat.put_bytes("ds", f"own-{worker}", f"{i}".encode(), kind="blob")
    cat.close()


def test_eight_processes_fifty_puts_each_lose_and_duplicate_nothing(tmp_path):
    root = str(tmp_path / "cat")
    Catalog(root).close()
    ctx = mp.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(root, w, PUTS)) for w in range(WRITERS)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    cat = Catalog(root)
    shared = cat.log("ds", "shared")
    assert [a.version for a in shared] == list(range(1, WRITERS * PUTS + 1))
    assert sorted((a.metadata["w"], a.metadata["i"]) for a in shared) == [
        (w, i) for w in range(WRITERS) for i in range(PUTS)]
    for w in range(WRITERS):
        assert [a.version for a in cat.log("ds", f"own-{w}")] == list(range(1, PUTS + 1))
    assert cat.verify().ok


CRASH_WRITER = textwrap.dedent("""
    import os, sys
    import pyarrow as pa
    from pdbv.catalog import Catalog
    cat = Catalog(sys.argv[1])
    print("ready", flush=True)
    i = 0
    while True:
        i += 1
        data = os.urandom(20000 + i)
        if i % 3 == 0:
            cat.put_table("ds", "t", pa.table({"v": list(range(i % 500))}), kind="table")
        else:
            cat.put_bytes("ds", f"a{i % 7}", data, kind="blob", metadata={"i": i})
""")


def test_writer_killed_with_sigkill_fifty_times_leaves_nothing_partial(tmp_path):
    root = str(tmp_path / "cat")
    Catalog(root).close()
    rng = random.Random(1234)
    env = dict(os.environ)
    for _ in range(50):
        proc = subprocess.Popen([sys.executable, "-c", CRASH_WRITER, root], stdout=subprocess.PIPE, env=env)
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(rng.uniform(0.0, 0.08))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    cat = Catalog(root)
    report = cat.verify()
    assert report.ok, (report.missing, report.corrupt)
    arts = cat.ls("ds", all_versions=True)
    assert arts, "the writers never committed anything"
    for a in arts:  # every visible artifact is complete: its bytes hash to its digest
        assert cat.objects.rehash(a.digest) == a.digest
    for name in {a.name for a in arts}:
        versions = [a.version for a in cat.log("ds", name)]
        assert versions == list(range(1, len(versions) + 1))
    # Killed writers leave only temporaries, which gc removes.
    cat.gc(dry_run=False, temporaries_older_than_s=0)
    assert list((cat.objects.root / "tmp").iterdir()) == []
    assert cat.verify().ok
