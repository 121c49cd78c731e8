"""Catalog integrity: read-only queries, gc beside writers, verified reads, self-contained
catalogs, reachable object stores, abandoned runs (real SQLite, DuckDB and processes)."""

from __future__ import annotations

import multiprocessing as mp
import os
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pyarrow as pa
import pytest

from pdbv.catalog import (
    Catalog,
    CatalogError,
    CorruptObjectError,
    InvalidReferenceError,
    QueryError,
    QueryRefusedError,
)

# -- 1. queries are read-only ----------------------------------------------------------------

def test_query_cannot_write_into_the_object_store(cat):
    art = cat.put_table("ds", "t", pa.table({"v": [1, 2, 3]}), kind="scores")
    target = cat.location(art)
    planted = cat.objects.root / "tmp" / "planted.part"
    for query in [f"COPY (SELECT 'x' AS x) TO '{target}' (FORMAT csv)",
                  f"COPY (SELECT 'x' AS x) TO '{planted}' (FORMAT csv)",
                  "CREATE TABLE x AS SELECT 1", "SET threads = 1", "ATTACH 'x.db'", "PRAGMA version",
                  f"EXPORT DATABASE '{cat.objects.root / 'tmp'}'", "SELECT 1; SELECT 2",
                  "CALL pragma_version()"]:
        with pytest.raises(QueryRefusedError):
            cat.sql(query)
    assert cat.verify().ok and not planted.exists()
    assert cat.read_table(art).column("v").to_pylist() == [1, 2, 3]
    # What reads still runs.
    assert cat.sql("SELECT sum(v) AS s FROM scores").to_pylist() == [{"s": 6}]
    assert cat.sql("WITH a AS (SELECT 2 AS n) SELECT n FROM a").to_pylist() == [{"n": 2}]
    assert cat.sql("EXPLAIN SELECT 1").num_rows >= 1


def test_a_view_over_a_non_parquet_object_is_a_typed_error(cat):
    # Bytes recorded as Parquet that are not Parquet: DuckDB's InvalidInputException before.
    cat.put_bytes("ds", "fake", b"not parquet at all", kind="scores", media_type="application/vnd.apache.parquet")
    with pytest.raises(QueryError):
        cat.sql("SELECT * FROM scores")


# -- 2. gc beside writers ------------------------------------------------------------------

POOL = 120


def _reusing_writer(root: str, worker: int, seed: int) -> None:
    cat = Catalog(root)
    rng = random.Random(seed)
    for i in range(40):
        # Half re-use old orphaned content (gc's candidates), half write new content.
        data = f"pool-{rng.randrange(POOL)}".encode() if i % 2 else f"new-{worker}-{i}".encode()
        cat.put_bytes("ds", f"w{worker}", data, kind="blob", metadata={"i": i})
    cat.close()


def _gc_loop(root: str, seconds: float) -> None:
    cat = Catalog(root)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        cat.gc(dry_run=False)
    cat.close()


def test_gc_racing_eight_writers_never_deletes_what_they_commit(tmp_path):
    root = str(tmp_path / "cat")
    cat = Catalog(root)
    pool = [cat.objects.put_bytes(f"pool-{k}".encode())[0] for k in range(POOL)]
    for digest in pool:  # orphans from long ago: gc may take any that no writer re-uses
        os.utime(cat.objects.location(digest), (0, 0))
    ctx = mp.get_context("spawn")
    gc_proc = ctx.Process(target=_gc_loop, args=(root, 6.0))
    gc_proc.start()
    writers = [ctx.Process(target=_reusing_writer, args=(root, w, w)) for w in range(8)]
    for p in writers:
        p.start()
    for p in writers + [gc_proc]:
        p.join(120)
        assert p.exitcode == 0
    arts = cat.ls("ds", all_versions=True)
    assert len(arts) > 8 * 20
    missing = [a.ref for a in arts if not cat.objects.exists(a.digest)]
    assert missing == []
    assert cat.verify().ok
    # gc did collect: the pool's objects that no writer re-used are gone.
    used = {a.digest for a in arts}
    assert any(not cat.objects.exists(d) for d in pool if d not in used)
    cat.close()


def test_commit_of_an_object_gc_removed_fails_loudly(cat):
    from pdbv.catalog import ArtifactSpec, IntegrityError

    digest, size = cat.objects.put_bytes(b"in flight")
    assert cat.gc(dry_run=False, grace_s=0).unreferenced == [digest]
    with pytest.raises(IntegrityError, match="not stored"):
        cat.commit([ArtifactSpec("ds", "x", "blob", digest, size)])
    assert cat.ls("ds") == [] if "ds" in {d["name"] for d in cat.datasets()} else True


# -- 3. verified reads ---------------------------------------------------------------------

def test_every_bit_flip_in_a_stored_motion_table_is_a_typed_corrupt_error(cat):
    table = pa.table({"frame": list(range(300)), "x": [float(i) / 7 for i in range(300)]})
    art = cat.put_table("ds", "take.motion", table, kind="motion")
    path = cat.location(art)
    original = Path(path).read_bytes()
    rng = random.Random(7)
    for _ in range(300):
        data = bytearray(original)
        bit = rng.randrange(len(data) * 8)
        data[bit // 8] ^= 1 << (bit % 8)
        with open(path, "wb") as f:
            f.write(data)
        for read in (cat.read_table, cat.get_bytes, cat.open):
            with pytest.raises(CorruptObjectError, match="ds/take.motion@1"):
                read(art)
        with pytest.raises(CorruptObjectError, match="ds/take.motion@1"):
            cat.sql("SELECT count(*) FROM motion")
    with open(path, "wb") as f:
        f.write(original)
    assert cat.read_table(art).equals(table)


# -- 4. copied catalogs are self-contained -------------------------------------------------

def test_a_copied_catalog_uses_and_collects_only_its_own_objects(tmp_path):
    a = Catalog(tmp_path / "cat")
    kept = a.put_bytes("ds", "x", b"referenced", kind="blob")
    orphan, _ = a.objects.put_bytes(b"orphan in the original")
    os.utime(a.objects.location(orphan), (0, 0))
    a.close()
    shutil.copytree(tmp_path / "cat", tmp_path / "cat2")
    b = Catalog(tmp_path / "cat2")
    assert b.objects.root == (tmp_path / "cat2" / "objects").resolve()
    b.gc(dry_run=False)
    b.close()
    a = Catalog(tmp_path / "cat")
    assert a.objects.exists(orphan) and a.get_bytes(kept) == b"referenced"
    # Moving works too.
    a.close()
    shutil.move(str(tmp_path / "cat"), str(tmp_path / "moved"))
    assert Catalog(tmp_path / "moved").get_bytes("ds/x") == b"referenced"


def test_an_objects_folder_outside_the_catalog_stays_absolute(tmp_path):
    c = Catalog(tmp_path / "cat", objects=str(tmp_path / "shared"))
    c.put_bytes("ds", "x", b"1", kind="blob")
    c.close()
    assert Catalog(tmp_path / "cat").objects.root == (tmp_path / "shared").resolve()


# -- 5. object stores workers cannot reach ---------------------------------------------------

def test_a_process_local_object_store_is_refused(tmp_path):
    with pytest.raises(CatalogError, match="worker processes cannot see it"):
        Catalog(tmp_path / "cat", objects="memory://objects")
    assert not (tmp_path / "cat" / "catalog.sqlite").exists() or \
        Catalog(tmp_path / "cat").objects_url.endswith("objects")


# -- 11. references out of range -----------------------------------------------------------

def test_a_huge_version_number_is_an_invalid_reference(cat):
    cat.put_bytes("ds", "x", b"1", kind="blob")
    with pytest.raises(InvalidReferenceError):
        cat.get("ds/x@99999999999999999999999")


# -- 12. abandoned runs --------------------------------------------------------------------

RUN_DRIVER = textwrap.dedent("""
    import sys, time
    from pdbv.catalog import Catalog
    cat = Catalog(sys.argv[1])
    print(cat.start_run("wf", "ds"), flush=True)
    time.sleep(600)
""")


def test_a_killed_run_shows_as_abandoned(tmp_path):
    root = tmp_path / "cat"
    Catalog(root).close()
    proc = subprocess.Popen([sys.executable, "-c", RUN_DRIVER, str(root)], stdout=subprocess.PIPE)
    run_id = int(proc.stdout.readline())
    cat = Catalog(root)
    assert cat.run(run_id)["status"] == "running"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert cat.run(run_id)["status"] == "abandoned"
    assert cat.runs()[0]["status"] == "abandoned"


def test_a_run_with_a_stale_heartbeat_is_abandoned(cat):
    from pdbv.catalog.core import HEARTBEAT_STALE_S

    run_id = cat.start_run("wf", "ds")
    cat._db.execute("UPDATE runs SET host = 'elsewhere', heartbeat = ? WHERE id = ?",
                    ("2000-01-01T00:00:00+00:00", run_id))
    assert cat.run(run_id)["status"] == "abandoned"
    cat.heartbeat(run_id)
    assert cat.run(run_id)["status"] == "running"
    assert HEARTBEAT_STALE_S > 0


# -- 14. only the commit that created a version calls it new --------------------------------

def _same_put(root: str, queue) -> None:
    cat = Catalog(root)
    art = cat.put_bytes("ds", "common", b"one common file", kind="blob")
    queue.put(art.new)


def test_eight_concurrent_puts_of_one_file_report_one_new_version(tmp_path):
    root = str(tmp_path / "cat")
    Catalog(root).close()
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_same_put, args=(root, queue)) for _ in range(8)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    flags = [queue.get(timeout=5) for _ in procs]
    assert flags.count(True) == 1
    assert [a.version for a in Catalog(root).log("ds", "common")] == [1]


# -- 11. untyped errors elsewhere ----------------------------------------------------------

def test_an_npz_with_object_arrays_is_a_typed_decode_error():
    import io

    import numpy as np

    from pdbv.workflows.codecs import codec
    from pdbv.workflows.errors import ArtifactDecodeError

    buf = io.BytesIO()
    np.savez(buf, bad=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ArtifactDecodeError, match="volume-sequence"):
        codec("volume-sequence").decode(buf.getvalue())
    with pytest.raises(ArtifactDecodeError):
        codec("motion").decode(b"PAR1 not really")


def test_query_csv_over_a_list_column_and_export_of_a_corrupt_motion_through_the_cli(tmp_path):
    from conftest import run_pdbv

    root = tmp_path / "cat"
    cat = Catalog(root)
    cat.put_table("ds", "t", pa.table({"v": [[1, 2], [3]], "s": [{"a": 1}, {"a": 2}]}), kind="scores")
    cat.close()
    out = run_pdbv("catalog", "query", "SELECT v, s FROM scores", "--csv", catalog=root)
    assert out.splitlines() == ['"v","s"', '"[1, 2]","{""a"": 1}"', '"[3]","{""a"": 2}"']
    refused = run_pdbv("catalog", "query", "COPY (SELECT 1) TO 'x.csv'", catalog=root, check=False, with_stderr=True)
    assert "read-only" in refused and "Traceback" not in refused


def test_catalog_init_refuses_a_memory_store_in_one_line(tmp_path):
    from conftest import run_pdbv

    out = run_pdbv("catalog", "init", "--objects", "memory://x", catalog=tmp_path / "cat", check=False,
                   with_stderr=True)
    assert "worker processes cannot see it" in out and "Traceback" not in out


def test_a_flipped_bit_in_a_motion_stops_export_and_runs_and_caches_nothing(tmp_path, dask_client):
    from conftest import run_pdbv

    from pdbv.ingest.samples import sample_paths
    from pdbv.workflows import RunFailed, run_workflow
    from pdbv.workflows.ingest import ingest_paths
    from pdbv.workflows.spec import load_workflow

    root = tmp_path / "cat"
    cat = Catalog(root)
    ingest_paths(cat, sample_paths()[:1], "flip", client=dask_client)
    [motion] = cat.ls("flip", kind="motion")
    path = cat.location(motion)
    data = bytearray(Path(path).read_bytes())
    data[len(data) // 2] ^= 0x10
    with open(path, "wb") as f:
        f.write(data)
    out = run_pdbv("export", "bvh", motion.ref, "-o", tmp_path / "x.bvh", catalog=root, check=False,
                   with_stderr=True)
    assert f"{motion.dataset}/{motion.name}@{motion.version} is corrupt" in out
    assert not (tmp_path / "x.bvh").exists()
    out = run_pdbv("catalog", "get", motion.ref, "-o", tmp_path / "out/", catalog=root, check=False,
                   with_stderr=True)
    assert "is corrupt" in out and not (tmp_path / "out").exists()
    with pytest.raises(RunFailed, match="CorruptObjectError"):
        run_workflow(cat, load_workflow("demo"), "flip", client=dask_client)
    assert cat.ls("flip", kind="features") == []
