"""A catalog whose objects live on S3, for real: s3fs against a moto S3 server on 127.0.0.1,
driven through the `pdbv` command with dask workers in separate processes (the README's
way to share a catalog between machines). Nothing here is mocked: the workers read and write
the bucket over HTTP, as they would read and write AWS's."""

from __future__ import annotations

import hashlib
import json

import pytest
from conftest import REPO, dask_processes, free_port, run_pdbv

SAMPLES = sorted((REPO / "ingest" / "samples" / "cmu").glob("131_0*.bvh"))
BUCKET = "pdbv-shared"


@pytest.fixture(scope="module")
def s3():
    """A moto S3 server on a free loopback port with one bucket; the environment that points
    boto at it (the standard AWS variables: nothing pdbv-specific), and an s3fs of it."""
    pytest.importorskip("s3fs")
    server_module = pytest.importorskip("moto.server")
    import s3fs

    port = free_port()
    server = server_module.ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    env = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1",
           "AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}", "AWS_EC2_METADATA_DISABLED": "true",
           "AWS_CONFIG_FILE": "/dev/null", "AWS_SHARED_CREDENTIALS_FILE": "/dev/null"}
    fs = s3fs.S3FileSystem(key="testing", secret="testing", endpoint_url=env["AWS_ENDPOINT_URL"])
    fs.mkdir(BUCKET)
    yield env, fs
    server.stop()


def _ingest_and_derive(catalog, prefix: str, env: dict, cluster: list[str]) -> dict:
    """`catalog init --objects s3://...`, then the three bundled CMU takes ingested and the
    derive workflow run on ``cluster`` (``--workers 2`` or ``--scheduler ADDR``); that run's record."""
    out = run_pdbv("catalog", "init", "--objects", f"s3://{BUCKET}/{prefix}", catalog=catalog, env=env)
    assert f"s3://{BUCKET}/{prefix}" in out
    out = run_pdbv("ingest", *SAMPLES, "--dataset", "cmu", *cluster, catalog=catalog, env=env)
    assert "3 new" in out
    out = run_pdbv("run", "derive", "--dataset", "cmu", *cluster, catalog=catalog, env=env)
    assert "succeeded" in out
    return json.loads(run_pdbv("runs", "show", "last", "--json", catalog=catalog, env=env))


def _stored_digests(fs, prefix: str) -> set[str]:
    return {p.rsplit("/", 1)[-1] for p in fs.find(f"{BUCKET}/{prefix}") if "/tmp/" not in p}


def _catalog_digests(catalog) -> set[str]:
    """The digests the catalog's artifacts reference (read from its SQLite metadata alone)."""
    import sqlite3

    with sqlite3.connect(catalog / "catalog.sqlite") as db:
        return {d for (d,) in db.execute("SELECT DISTINCT digest FROM artifacts")}


def test_a_local_cluster_ingests_and_derives_into_s3(s3, tmp_path):
    env, fs = s3
    catalog = tmp_path / "catalog"
    run = _ingest_and_derive(catalog, "local-cluster", env, ["--workers", "2"])
    assert run["status"] == "succeeded" and len(run["task_records"]) == 5
    # Every task ran on one of the run's own worker processes, and says which.
    assert all(t["worker"].startswith("tcp://127.0.0.1:") for t in run["task_records"])
    # The objects are in the bucket, and only there: the catalog folder holds the metadata.
    assert _stored_digests(fs, "local-cluster") == _catalog_digests(catalog)
    assert not (catalog / "objects").exists()
    # Without credentials the store cannot be opened, and the error says which store.
    refused = run_pdbv("catalog", "datasets", catalog=catalog, check=False, with_stderr=True,
                       env=dict(env, AWS_ACCESS_KEY_ID="", AWS_SECRET_ACCESS_KEY=""))
    assert f"cannot open object store s3://{BUCKET}/local-cluster: NoCredentialsError" in refused


def test_an_external_scheduler_and_two_workers_share_the_s3_store_and_gc_cleans_it(s3, tmp_path):
    env, fs = s3
    catalog = tmp_path / "catalog"
    with dask_processes(2, env) as address:
        from distributed import Client

        with Client(address, timeout="30s") as client:
            workers = set(client.scheduler_info()["workers"])
        run = _ingest_and_derive(catalog, "external", env, ["--scheduler", address])
    assert run["status"] == "succeeded" and run["scheduler"] == address
    ran_on = {t["worker"] for t in run["task_records"]}
    assert ran_on <= workers and len(workers) == 2
    digests = _catalog_digests(catalog)
    assert _stored_digests(fs, "external") == digests

    verify = json.loads(run_pdbv("catalog", "verify", "--json", catalog=catalog, env=env))
    assert verify["checked"] == len(digests) and not verify["missing"] and not verify["corrupt"]
    # An object no artifact references (a writer that died before its commit): gc finds it,
    # a dry run keeps it, --apply removes it and nothing else.
    orphan = b"left behind by a worker that died"
    digest = hashlib.sha256(orphan).hexdigest()
    fs.pipe_file(f"{BUCKET}/external/{digest[:2]}/{digest}", orphan)
    dry = json.loads(run_pdbv("catalog", "gc", "--grace", "0", "--json", catalog=catalog, env=env))
    assert dry["unreferenced"] == [digest] and fs.exists(f"{BUCKET}/external/{digest[:2]}/{digest}")
    run_pdbv("catalog", "gc", "--grace", "0", "--apply", catalog=catalog, env=env)
    assert _stored_digests(fs, "external") == digests
    # What the workers wrote reads back out as an ordinary file.
    picture = tmp_path / "groups.png"
    run_pdbv("catalog", "get", "cmu/groups.report", "-o", picture, catalog=catalog, env=env)
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
