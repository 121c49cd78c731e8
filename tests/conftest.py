"""Shared fixtures: real data locations, fresh catalogs, one dask LocalCluster per session."""

from __future__ import annotations

import contextlib
import os
import subprocess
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
    pdbv = str(Path(sys.executable).parent / "pdbv")
    args = [str(a) for a in args] if env else on_shared_cluster(args)
    proc = subprocess.run([pdbv, *args], capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, **(env or {}), PDBV_CATALOG=str(catalog)), stdin=subprocess.DEVNULL,
                          cwd=cwd)
    if check:
        assert proc.returncode == 0, f"pdbv {' '.join(map(str, args))}: {proc.stdout}{proc.stderr}"
    return proc.stdout + proc.stderr if with_stderr else proc.stdout


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory):
    """`pdbv demo --workers 2` run once, as a new user runs it: from an empty folder, on its own
    LocalCluster, with this process's environment. Yields (folder, completed process). The
    demo takes about 90 s here, so the README tour and the demo test go on from copies of the
    folder (:func:`copy_demo`; the catalog keeps its objects' location relative to itself)."""
    folder = tmp_path_factory.mktemp("demo")
    pdbv = str(Path(sys.executable).parent / "pdbv")
    env = {k: v for k, v in os.environ.items() if k != "PDBV_CATALOG"}
    proc = subprocess.run([pdbv, "demo", "--workers", "2"], cwd=folder, capture_output=True, text=True,
                          timeout=600, env=env, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, f"pdbv demo:\n{proc.stdout}\n{proc.stderr}"
    yield folder, proc


def copy_demo(demo_run, dest: Path) -> subprocess.CompletedProcess:
    """Everything the session's demo left in its folder, copied into ``dest``; the demo's run."""
    import shutil

    folder, proc = demo_run
    shutil.copytree(folder, dest, dirs_exist_ok=True)
    return proc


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


class HeadlessChromium:
    """Debian's Chromium, headless, driven over the DevTools protocol on a pipe
    (``--remote-debugging-pipe``: JSON messages, NUL-terminated, on file descriptors 3 and
    4), with nothing but the standard library. Collects what a developer's console shows:
    console calls by type, uncaught exceptions and log entries (failed loads among them)."""

    def __init__(self, width: int = 1200, height: int = 900):
        import shutil
        import subprocess
        import tempfile

        binary = shutil.which("chromium")
        assert binary, "chromium is missing: scripts/setup --dev installs Debian's chromium package"
        self._profile = tempfile.TemporaryDirectory()
        to_browser, self._send_fd = os.pipe()
        self._read_fd, from_browser = os.pipe()

        def descriptors():
            os.dup2(to_browser, 3)
            os.dup2(from_browser, 4)

        # The flags this machine's notes give: no sandbox as root, and no background
        # connections to a network that refuses them.
        self.proc = subprocess.Popen(
            [binary, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={self._profile.name}", f"--window-size={width},{height}", "--remote-debugging-pipe",
             # 3 and 4 kept too: the descriptors are moved there before the others are closed.
             "about:blank"], preexec_fn=descriptors, pass_fds=(3, 4, to_browser, from_browser),
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_browser)
        os.close(from_browser)
        self.width, self._buffer, self._next_id, self.events = width, b"", 0, []
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Runtime", "Log", "Page"):
            self.call(f"{domain}.enable", session=self.session)

    def _message(self) -> dict:
        import json

        while b"\0" not in self._buffer:
            chunk = os.read(self._read_fd, 1 << 16)
            assert chunk, "chromium closed its DevTools pipe"
            self._buffer += chunk
        raw, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(raw)

    def call(self, method: str, session: str | None = None, **params) -> dict:
        import json

        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params}
        if session:
            message["sessionId"] = session
        os.write(self._send_fd, json.dumps(message).encode() + b"\0")
        while True:
            reply = self._message()
            if reply.get("id") == self._next_id:
                assert "error" not in reply, f"{method}: {reply['error']}"
                return reply.get("result", {})
            self.events.append(reply)

    def open(self, url: str, settle_s: float = 1.5) -> None:
        """Load ``url``, wait for its load event, then let its scripts run ``settle_s`` seconds."""
        import time

        self.call("Page.navigate", session=self.session, url=url)
        while not any(e.get("method") == "Page.loadEventFired" for e in self.events):
            self.events.append(self._message())
        deadline = time.monotonic() + settle_s
        while time.monotonic() < deadline:
            self.evaluate("1")
            time.sleep(0.1)

    def evaluate(self, expression: str):
        return self.call("Runtime.evaluate", session=self.session, expression=expression,
                         returnByValue=True)["result"].get("value")

    def screenshot(self, path) -> None:
        import base64

        height = self.evaluate("document.documentElement.scrollHeight")
        data = self.call("Page.captureScreenshot", session=self.session, format="png", captureBeyondViewport=True,
                         clip={"x": 0, "y": 0, "width": self.width, "height": height, "scale": 1})["data"]
        Path(path).write_bytes(base64.b64decode(data))

    def console(self) -> list[tuple[str, str]]:
        """(kind, text) of every console call, uncaught exception and log entry so far:
        kind is the console call's type (log, error, ...), ``exception``, or ``log-<level>``."""
        out = []
        for e in self.events:
            p = e.get("params", {})
            if e.get("method") == "Runtime.consoleAPICalled":
                out.append((p["type"], " ".join(str(a.get("value", a.get("description", ""))) for a in p["args"])))
            elif e.get("method") == "Runtime.exceptionThrown":
                d = p["exceptionDetails"]
                out.append(("exception", d.get("exception", {}).get("description", d.get("text", ""))))
            elif e.get("method") == "Log.entryAdded":
                out.append((f"log-{p['entry']['level']}", p["entry"]["text"]))
        return out

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except Exception:
            self.proc.kill()
        os.close(self._send_fd)
        os.close(self._read_fd)
        self._profile.cleanup()
