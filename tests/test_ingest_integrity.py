"""Ingest under hostile conditions: per-file outcomes, nothing left behind (issue "Integrity"
items 6, 8, 9, 10 and 14), with real dask, SQLite and file systems."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import shutil
import subprocess
import uuid
from pathlib import Path

import pytest
from mcap_fuzz import base_case, build

from pdbv.catalog import Catalog
from pdbv.ingest.samples import sample_paths
from pdbv.workflows.ingest import ingest_paths


def _orphans(cat: Catalog) -> list[str]:
    referenced = cat.referenced_digests()
    return [d for d in cat.objects.iter_digests() if d not in referenced]


def _temporaries(cat: Catalog) -> list[str]:
    return sorted(p.name for p in (cat.objects.root / "tmp").iterdir())


def test_bad_sessions_fail_alone_and_leave_no_objects(cat, dask_client, tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    shutil.copy(sample_paths()[0], folder / "walk.bvh")
    (folder / "good.mcap").write_bytes(build(base_case()))
    inf_rate = base_case()
    inf_rate["metadata"]["frame_rate"] = "inf"
    (folder / "inf-rate.mcap").write_bytes(build(inf_rate))
    pixels = base_case()
    log_time, fmt, data = pixels["images"]["c0"][0]
    pixels["images"]["c0"][0] = (log_time, fmt, data[:40] + bytes(len(data) - 40))
    (folder / "bad-pixels.mcap").write_bytes(build(pixels))
    report = ingest_paths(cat, [folder], "mixed", client=dask_client)
    failed = {Path(p).name: e for p, e in report.failed}
    assert set(failed) == {"inf-rate.mcap", "bad-pixels.mcap"}
    assert "frame_rate" in failed["inf-rate.mcap"] and "does not decode" in failed["bad-pixels.mcap"]
    assert sorted(Path(p).name for p, _, _ in report.ingested) == ["good.mcap", "walk.bvh"]
    assert _orphans(cat) == [] and _temporaries(cat) == []


def test_file_names_that_are_not_artifact_names_are_ingested_under_valid_ones(cat, dask_client, tmp_path):
    folder = tmp_path / "names"
    folder.mkdir()
    take = sample_paths()[0]
    shutil.copy(take, folder / "take1..bvh")
    shutil.copy(take, folder / ("x" * 199 + ".bvh"))
    shutil.copy(sample_paths()[1], folder / "ok.bvh")
    report = ingest_paths(cat, [folder], "names", client=dask_client)
    assert report.failed == []
    assert len(report.ingested) == 3
    members = sorted(a.member for a in cat.ls("names", kind="motion"))
    assert "take1" in members and any(m.startswith("xxx") and len(m) <= 120 for m in members)
    assert _orphans(cat) == []


def test_symbolic_links_out_of_the_folder_are_not_followed(cat, dask_client, tmp_path):
    secret = tmp_path / "secret.bvh"
    secret.write_text("root:$6$secret-hash-that-must-not-be-echoed:19000:0:99999:7:::\n")
    folder = tmp_path / "linked"
    folder.mkdir()
    shutil.copy(sample_paths()[0], folder / "real.bvh")
    (folder / "shadow.bvh").symlink_to(secret)
    (folder / "inside.bvh").symlink_to(folder / "real.bvh")  # a link within the folder is fine
    report = ingest_paths(cat, [folder], "links", client=dask_client)
    failed = {Path(p).name: e for p, e in report.failed}
    assert list(failed) == ["shadow.bvh"] and "symbolic link" in failed["shadow.bvh"]
    assert "secret-hash" not in repr(report.failed) + repr(cat.runs())
    assert sorted(Path(p).name for p, _, _ in report.ingested) == ["inside.bvh", "real.bvh"]
    # Asked for, the link is followed (and this one then fails to parse, with an excerpt).
    followed = ingest_paths(cat, [folder], "links2", client=dask_client, follow_links=True)
    assert [Path(p).name for p, _ in followed.failed] == ["shadow.bvh"]


@contextlib.contextmanager
def _tmpfs(path: Path, size: str):
    path.mkdir()
    try:
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], check=True,
                       capture_output=True)
    except (subprocess.CalledProcessError, FileNotFoundError) as exc:
        pytest.skip(f"cannot mount a tmpfs here ({exc}): the disk-full test needs root")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def test_a_full_disk_fails_each_file_with_its_reason_and_leaves_nothing(dask_client, tmp_path):
    with _tmpfs(tmp_path / "small", "1600k") as disk:
        cat = Catalog(disk / "cat")
        paths = sample_paths()[:4]
        report = ingest_paths(cat, paths, "full", client=dask_client)
        assert len(report.ingested) + len(report.failed) == len(paths)
        assert report.failed, "the disk was meant to fill up"
        assert all("No space left on device" in e or "disk is full" in e for _, e in report.failed), report.failed
        assert _temporaries(cat) == [] and _orphans(cat) == []
        assert cat.verify().ok
        cat.close()


def test_a_read_only_catalog_fails_each_file_and_changes_nothing(dask_client, tmp_path):
    with _tmpfs(tmp_path / "ro", "64m") as disk:
        cat = Catalog(disk / "cat")
        ingest_paths(cat, sample_paths()[:1], "ro", client=dask_client)
        cat.close()
        before = sorted(p.name for p in (disk / "cat").rglob("*"))
        subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True)
        try:
            from pdbv.catalog import StorageError

            with pytest.raises(StorageError, match="read-only|readonly"):
                cat = Catalog(disk / "cat")
                ingest_paths(cat, sample_paths()[1:3], "ro", client=dask_client)
        finally:
            subprocess.run(["mount", "-o", "remount,rw", str(disk)], check=True)
        assert sorted(p.name for p in (disk / "cat").rglob("*")) == before


def _ingest_common(root: str, address: str, path: str, queue) -> None:
    report = ingest_paths(Catalog(root), [path], "shared", scheduler=address)
    queue.put([cached for _, _, cached in report.ingested])


def test_eight_concurrent_ingests_of_one_file_report_it_new_once(tmp_path, dask_client):
    root = str(tmp_path / "cat")
    Catalog(root).close()
    common = tmp_path / f"common-{uuid.uuid4().hex[:6]}.bvh"
    shutil.copy(sample_paths()[0], common)
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    address = dask_client.scheduler.address
    procs = [ctx.Process(target=_ingest_common, args=(root, address, str(common), queue)) for _ in range(8)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(240)
        assert p.exitcode == 0
    outcomes = [queue.get(timeout=5) for _ in procs]
    assert all(len(o) == 1 for o in outcomes)
    assert [o[0] for o in outcomes].count(False) == 1, outcomes  # one "new", seven "unchanged"
    assert [a.version for a in Catalog(root).log("shared", f"{common.stem}.motion")] == [1]
