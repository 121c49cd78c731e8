"""The catalog: round trips, versions, idempotence, lineage, tags, integrity, hostile input."""

from __future__ import annotations

import json
import os

import pyarrow as pa
import pytest

from pdbv.catalog import (
    Catalog,
    CatalogError,
    InvalidNameError,
    InvalidReferenceError,
    NotFoundError,
    QueryError,
    parse_ref,
    sha256_bytes,
)


def test_put_get_round_trip_bytes_file_and_table(cat, tmp_path):
    a = cat.put_bytes("ds", "blob", b"hello", kind="blob", metadata={"label": "walk"})
    assert a.ref == "ds/blob@1" and a.digest == sha256_bytes(b"hello") and a.size == 5
    assert cat.get_bytes("ds/blob") == b"hello"
    src = tmp_path / "f.bin"
    src.write_bytes(os.urandom(3 << 20))
    f = cat.put_file("ds", "file", src, kind="blob")
    with cat.open(f) as fh:
        assert fh.read() == src.read_bytes()
    table = pa.table({"x": [1, 2, 3], "y": ["a", "b", "c"]})
    t = cat.put_table("ds", "tab", table, kind="table")
    assert cat.read_table(t).equals(table)
    assert cat.get(t.id) == t == cat.get("ds/tab@1")


def test_versions_are_numbered_per_name_and_immutable(cat):
    v1 = cat.put_bytes("ds", "x", b"1", kind="blob")
    v2 = cat.put_bytes("ds", "x", b"2", kind="blob")
    other = cat.put_bytes("ds", "y", b"1", kind="blob")
    assert (v1.version, v2.version, other.version) == (1, 2, 1)
    assert cat.get("ds/x").version == 2
    assert cat.get_bytes("ds/x@1") == b"1"
    assert [a.version for a in cat.log("ds", "x")] == [1, 2]
    assert {a.ref for a in cat.ls("ds")} == {"ds/x@2", "ds/y@1"}
    assert len(cat.ls("ds", all_versions=True)) == 3


def test_same_content_lineage_and_producer_is_idempotent(cat):
    src = cat.put_bytes("ds", "src", b"raw", kind="blob")
    a = cat.put_bytes("ds", "out", b"result", kind="blob", parents=[(src, "source")], producer="p", code_version="1")
    b = cat.put_bytes("ds", "out", b"result", kind="blob", parents=[(src, "source")], producer="p", code_version="1")
    assert a == b and len(cat.log("ds", "out")) == 1
    c = cat.put_bytes("ds", "out", b"result", kind="blob", parents=[(src, "source")], producer="p", code_version="2")
    assert c.version == 2  # a different producer version is a different derivation
    # the first derivation made again: no new version, and it is the current one again
    again = cat.put_bytes("ds", "out", b"result", kind="blob", parents=[(src, "source")], producer="p", code_version="1")
    assert again.version == 1 and cat.get("ds/out").version == 1 and len(cat.log("ds", "out")) == 2
    assert [a.version for a in cat.ls("ds", name="out")] == [1]
    assert cat.sql("SELECT version FROM artifacts WHERE name = 'out' AND latest").to_pylist() == [{"version": 1}]


def test_lineage_up_and_down(cat):
    raw = cat.put_bytes("ds", "raw", b"r", kind="blob")
    mid = cat.put_bytes("ds", "mid", b"m", kind="blob", parents=[(raw, "source")])
    top = cat.put_bytes("ds", "top", b"t", kind="blob", parents=[(mid, "input"), (raw, "reference")])
    up = cat.lineage(top)
    assert {(e["artifact"].name, e["role"], e["depth"]) for e in up} == {
        ("mid", "input", 1), ("raw", "reference", 1), ("raw", "source", 2)}
    down = cat.lineage(raw, direction="down")
    assert {e["artifact"].name for e in down} == {"mid", "top"}
    assert [p.name for p, _ in cat.parents(mid)] == ["raw"]
    assert cat.lineage(top, depth=1) and all(e["depth"] == 1 for e in cat.lineage(top, depth=1))


def test_tags_are_movable_pointers(cat):
    cat.put_bytes("ds", "x", b"1", kind="blob")
    cat.put_bytes("ds", "x", b"2", kind="blob")
    cat.tag("ds/x@1", "prod")
    assert cat.get("ds/x@prod").version == 1
    cat.tag("ds/x@2", "prod")
    assert cat.get("ds/x@prod").version == 2
    assert [t["tag"] for t in cat.tags("ds", "x")] == ["prod"]
    cat.untag("ds", "x", "prod")
    with pytest.raises(NotFoundError):
        cat.get("ds/x@prod")
    with pytest.raises(InvalidNameError):
        cat.tag("ds/x@1", "123")  # digits mean versions


def test_verify_catches_flipped_byte_and_missing_object(cat):
    a = cat.put_bytes("ds", "a", b"a" * 1000, kind="blob")
    b = cat.put_bytes("ds", "b", b"b" * 1000, kind="blob")
    assert cat.verify().ok
    path = cat.location(a)
    with open(path, "rb") as f:
        data = bytearray(f.read())
    data[500] ^= 0x01
    os.chmod(path, 0o644)
    with open(path, "wb") as f:
        f.write(data)
    os.remove(cat.location(b))
    report = cat.verify()
    assert not report.ok
    assert [c["digest"] for c in report.corrupt] == [a.digest]
    assert [m["digest"] for m in report.missing] == [b.digest]
    assert report.corrupt[0]["artifacts"] == ["ds/a@1"]


def test_gc_keeps_referenced_objects_and_is_dry_by_default(cat):
    keep = cat.put_bytes("ds", "keep", b"keep", kind="blob")
    orphan, _ = cat.objects.put_bytes(b"orphan bytes")
    fresh, _ = cat.objects.put_bytes(b"a commit in flight")  # unreferenced, but just written
    os.utime(cat.objects.location(orphan), (0, 0))
    (cat.objects.root / "tmp" / "dead.part").write_bytes(b"partial")
    os.utime(cat.objects.root / "tmp" / "dead.part", (0, 0))
    dry = cat.gc()
    assert dry.dry_run and dry.unreferenced == [orphan] and dry.temporaries == ["dead.part"]
    assert cat.objects.exists(orphan)
    done = cat.gc(dry_run=False)
    assert done.unreferenced == [orphan] and done.bytes == len(b"orphan bytes")
    assert not cat.objects.exists(orphan) and cat.objects.exists(keep.digest)
    assert cat.objects.exists(fresh)
    assert not (cat.objects.root / "tmp" / "dead.part").exists()
    assert cat.verify().ok
    log = cat._read("SELECT digest, action FROM gc_log")
    assert log == [(orphan, "deleted")]


@pytest.mark.parametrize("name", ["../etc", "a/b", "..", ".hidden", "a\x00b", "x\ny", "a b", "", "q'; DROP TABLE artifacts; --",
                                  "a@b", "x" * 201, "naïve"])
def test_hostile_names_are_rejected(cat, name):
    with pytest.raises(InvalidNameError):
        cat.put_bytes(name, "ok", b"x", kind="blob")
    with pytest.raises(InvalidNameError):
        cat.put_bytes("ok", name, b"x", kind="blob")
    assert not any(p.name.startswith("etc") for p in cat.root.parent.iterdir())


def test_hostile_references_and_filters_are_rejected_or_inert(cat):
    cat.put_bytes("ds", "x", b"1", kind="blob", metadata={"label": "walk"})
    for ref in ["ds", "ds/x/y", "../x", "ds/x@", "ds/../x", "ds/x@1;DROP"]:
        with pytest.raises((InvalidReferenceError, InvalidNameError)):
            cat.get(ref)
    # A SQL-looking value is a value: it matches nothing and breaks nothing.
    assert cat.ls("ds", where={"label": "walk' OR '1'='1"}) == []
    assert cat.ls("ds", kind="blob' OR 1=1 --") == []
    with pytest.raises(InvalidNameError):
        cat.ls("ds", where={"label') OR 1=1 --": "x"})
    assert [a.name for a in cat.ls("ds", where={"label": "walk"})] == ["x"]
    assert cat._read("SELECT count(*) FROM artifacts") == [(1,)]


def test_sql_over_metadata_and_parquet_contents(cat):
    cat.put_table("ds", "t1", pa.table({"clip": ["a", "b"], "v": [1.0, 2.0]}), kind="table",
                  metadata={"table": "scores", "label": "walk"})
    cat.put_table("ds2", "t1", pa.table({"clip": ["c"], "v": [5.0], "extra": [1]}), kind="table",
                  metadata={"table": "scores"})
    rows = cat.sql("SELECT _dataset, clip, v FROM scores ORDER BY clip").to_pylist()
    assert rows == [{"_dataset": "ds", "clip": "a", "v": 1.0}, {"_dataset": "ds", "clip": "b", "v": 2.0},
                    {"_dataset": "ds2", "clip": "c", "v": 5.0}]
    n = cat.sql("SELECT count(*) AS n FROM artifacts WHERE metadata->>'label' = ?", ["walk"]).to_pylist()
    assert n == [{"n": 1}]
    # A new version replaces the old one in the views (latest only by default).
    cat.put_table("ds", "t1", pa.table({"clip": ["z"], "v": [9.0]}), kind="table", metadata={"table": "scores"})
    assert cat.sql("SELECT clip FROM scores WHERE _dataset = 'ds'").to_pylist() == [{"clip": "z"}]
    assert cat.sql("SELECT count(*) AS n FROM scores", all_versions=True).to_pylist() == [{"n": 4}]


def test_sql_cannot_reach_outside_the_catalog(cat, tmp_path):
    cat.put_bytes("ds", "x", b"1", kind="blob")
    secret = tmp_path / "secret.csv"
    secret.write_text("a\n1\n")
    for query in [f"SELECT * FROM read_csv('{secret}')", "SET enable_external_access = true",
                  f"COPY (SELECT 1) TO '{tmp_path / 'out.csv'}'", "INSTALL sqlite"]:
        with pytest.raises(QueryError):
            cat.sql(query)
    assert not (tmp_path / "out.csv").exists()


def test_reopen_keeps_everything_and_refuses_a_different_object_store(tmp_path):
    c = Catalog(tmp_path / "c")
    c.put_bytes("ds", "x", b"1", kind="blob")
    c.close()
    c2 = Catalog(tmp_path / "c", create=False)
    assert c2.get_bytes("ds/x") == b"1"
    with pytest.raises(CatalogError):
        Catalog(tmp_path / "c", objects=str(tmp_path / "elsewhere"))
    with pytest.raises(NotFoundError):
        Catalog(tmp_path / "missing", create=False)


def test_fsspec_object_store(tmp_path):
    # fsspec's "local://" protocol: the fsspec code path, on a store worker processes reach.
    c = Catalog(tmp_path / "meta", objects=f"local://{tmp_path / 'shared-objects'}")
    a = c.put_bytes("ds", "x", b"remote bytes", kind="blob")
    c.put_table("ds", "t", pa.table({"v": [1, 2]}), kind="table")
    assert c.get_bytes(a) == b"remote bytes"
    assert c.location(a).startswith("file://")
    assert c.read_table("ds/t").column("v").to_pylist() == [1, 2]
    assert c.verify().ok
    orphan, _ = c.objects.put_bytes(b"orphan")
    assert c.gc(dry_run=False).unreferenced == []  # within the grace period
    assert c.gc(dry_run=False, grace_s=0).unreferenced == [orphan]


def test_parse_ref():
    assert parse_ref("ds/name") == ("ds", "name", None)
    assert parse_ref("ds/name.motion@3") == ("ds", "name.motion", 3)
    assert parse_ref("ds/name@prod") == ("ds", "name", "prod")


def test_runs_and_task_memo(cat):
    run = cat.start_run("wf", "ds", {"a": 1})
    art = cat.put_bytes("ds", "x", b"1", kind="blob")
    spec_task = dict(stage="s", member=None, task_key="k" * 64, status="done", seconds=0.5)
    cat.record_task(run, spec_task)
    cat.finish_run(run, "succeeded")
    assert cat.task_outputs("k" * 64) is None
    from pdbv.catalog import ArtifactSpec

    d, n = cat.objects.put_bytes(b"2")
    [a] = cat.commit([ArtifactSpec("ds", "y", "blob", d, n, parents=[(art, "input")])], run_id=run,
                     task=dict(spec_task, task_key="m" * 64), task_outputs={"out": 0})
    assert cat.task_outputs("m" * 64) == {"out": a}
    info = cat.run(run)
    assert info["status"] == "succeeded" and len(info["task_records"]) == 2
    assert json.loads(json.dumps(cat.runs()))[0]["id"] == run


def test_a_catalog_made_before_task_workers_were_recorded_opens_and_records_them(tmp_path):
    import sqlite3

    from pdbv.catalog import Catalog

    Catalog(tmp_path / "c").close()
    with sqlite3.connect(tmp_path / "c" / "catalog.sqlite") as db:  # the tasks table as an earlier pdbv made it
        columns = ", ".join(r[1] for r in db.execute("PRAGMA table_info(tasks)") if r[1] != "worker")
        db.executescript(f"CREATE TABLE earlier AS SELECT {columns} FROM tasks; DROP TABLE tasks; "
                         "ALTER TABLE earlier RENAME TO tasks;")
    cat = Catalog(tmp_path / "c")
    run = cat.start_run("wf", "ds", {})
    cat.record_task(run, dict(stage="s", member=None, task_key="k" * 64, status="done", worker="tcp://10.0.0.7:4001"))
    cat.record_task(run, dict(stage="s", member="m", task_key="j" * 64, status="cached", cache_hit=True))
    assert [t["worker"] for t in cat.run(run)["task_records"]] == ["tcp://10.0.0.7:4001", None]
    cat.close()
