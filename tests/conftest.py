"""Shared fixtures: real data locations, fresh catalogs, one dask LocalCluster per session."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = Path(os.environ.get("PDBV_SHARED_DATA", REPO.parent / "shared" / "data"))
sys.path.insert(0, str(Path(__file__).resolve().parent))  # test stage modules for workers


def shared_bvh_files() -> list[Path]:
    return sorted(SHARED_DATA.rglob("*.bvh")) if SHARED_DATA.exists() else []


needs_shared_data = pytest.mark.skipif(
    not SHARED_DATA.exists(), reason=f"real motion data not found at {SHARED_DATA} (set PDBV_SHARED_DATA)")


@pytest.fixture
def cat(tmp_path):
    from pdbv.catalog import Catalog

    c = Catalog(tmp_path / "catalog")
    yield c
    c.close()


@pytest.fixture(scope="session")
def dask_client():
    """A real dask.distributed LocalCluster (2 worker processes), shared by the session."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=50)
    client = Client(cluster)
    tests_dir = str(Path(__file__).resolve().parent)
    client.run(lambda: sys.path.insert(0, tests_dir))
    yield client
    client.close()
    cluster.close()


SHARED_SCHEDULER: list = []  # the session cluster's address, once it runs


@pytest.fixture(scope="session", autouse=True)
def _shared_scheduler(dask_client):
    """CLI tests run their `pdbv` subprocesses on the session's cluster (--scheduler) instead
    of starting a LocalCluster in each; the README tour still starts its own, as users do."""
    SHARED_SCHEDULER.append(dask_client.scheduler.address)
    yield
    SHARED_SCHEDULER.clear()


def on_shared_cluster(args) -> list[str]:
    """``args`` with ``--workers N`` replaced by ``--scheduler`` of the session cluster."""
    args = [str(a) for a in args]
    if SHARED_SCHEDULER and "--workers" in args:
        k = args.index("--workers")
        args[k:k + 2] = ["--scheduler", SHARED_SCHEDULER[0]]
    return args


def run_pdbv(*args, catalog, check=True, timeout=300, with_stderr=False, env=None, cwd=None):
    """Run the installed ``pdbv`` command as a user would, against catalog ``catalog``; its
    standard output (and error, with ``with_stderr``). With ``env`` (more environment
    variables), ``--workers N`` starts the command's own LocalCluster, whose workers see them."""
    import subprocess

    pdbv = str(Path(sys.executable).parent / "pdbv")
    args = [str(a) for a in args] if env else on_shared_cluster(args)
    proc = subprocess.run([pdbv, *args], capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, **(env or {}), PDBV_CATALOG=str(catalog)), stdin=subprocess.DEVNULL,
                          cwd=cwd)
    if check:
        assert proc.returncode == 0, f"pdbv {' '.join(map(str, args))}: {proc.stdout}{proc.stderr}"
    return proc.stdout + proc.stderr if with_stderr else proc.stdout


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def dask_processes(n_workers: int, env: dict):
    """A `dask scheduler` and ``n_workers`` `dask worker` processes started as a user starts
    them, with environment ``env``; yields the scheduler's address once every worker joined."""
    import shutil
    import subprocess

    from distributed import Client

    bindir = Path(sys.executable).parent
    dask = str(bindir / "dask") if (bindir / "dask").exists() else shutil.which("dask")
    address = f"tcp://127.0.0.1:{free_port()}"
    quiet = dict(env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
                               "--dashboard-address", ":0"], **quiet)]
    try:
        procs += [subprocess.Popen([dask, "worker", address, "--nworkers", "1", "--nthreads", "1",
                                    "--dashboard-address", ":0"], **quiet) for _ in range(n_workers)]
        with Client(address, timeout="30s") as client:
            client.wait_for_workers(n_workers, timeout=60)
        yield address
    finally:
        for p in procs[::-1]:
            p.terminate()
        for p in procs[::-1]:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()


def rerun_recording_summary(path) -> dict:
    """A Rerun recording read back with rerun's own reader: per entity path, the rows logged
    and the values of the ``time`` timeline they were logged at (empty for static data)."""
    import rerun.chunk

    store = rerun.chunk.RrdReader(str(path)).stream().collect()
    summary: dict = {}
    for chunk in store.stream().to_chunks():
        entry = summary.setdefault(chunk.entity_path, {"rows": 0, "times": set(), "timelines": set()})
        entry["rows"] += chunk.num_rows
        entry["timelines"] |= set(chunk.timeline_names)
        if "time" in chunk.timeline_names:
            entry["times"] |= {t.total_seconds() for t in chunk.to_record_batch().column("time").to_pandas()}
    return summary
