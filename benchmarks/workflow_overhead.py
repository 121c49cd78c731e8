"""Per-task overhead of the pdbv runner against bare dask submits of the same no-op tasks.

Both run in one process on one LocalCluster (2 worker processes): N bare
``client.submit(noop)`` + gather, then a pdbv workflow whose one stage fans out over N
dataset members and does nothing but copy 16 bytes (so what is timed is the runner:
task keys, input reads, object writes, one catalog transaction per task), then the same
workflow again (all cache hits).

    python benchmarks/workflow_overhead.py [--n 200] [--data DIR] [--json OUT]

``--data DIR``: the members' blobs are the folder's files (cycled to N) instead of 16 bytes, so
that object reads and writes of real file sizes are in the time; the bare dask tasks carry the
same bytes.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import noop_stage  # noqa: E402,F401
from _common import add_data_and_json_arguments, print_table, write_json  # noqa: E402

from pdbv.catalog import Catalog  # noqa: E402
from pdbv.workflows import parse_workflow, run_workflow  # noqa: E402


def noop(x):
    return x


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=200)
    add_data_and_json_arguments(parser, "A folder whose files become the tasks' inputs (default: 16 bytes each).")
    args = parser.parse_args()
    if args.data:
        files = sorted(p for p in Path(args.data).rglob("*") if p.is_file())
        if not files:
            raise SystemExit(f"--data {args.data}: no files")
        blobs = [files[i % len(files)].read_bytes() for i in range(args.n)]
    else:
        blobs = [f"{i:016d}".encode() for i in range(args.n)]
    from distributed import Client, LocalCluster

    here = str(Path(__file__).resolve().parent)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=50) as cluster, Client(cluster) as client, tempfile.TemporaryDirectory() as tmp:
        client.run(lambda: sys.path.insert(0, here))
        client.gather(client.map(noop, range(10), pure=False))  # warm up the workers
        t0 = time.perf_counter()
        futures = [client.submit(noop, blobs[i], pure=False) for i in range(args.n)]
        client.gather(futures)
        bare = time.perf_counter() - t0

        cat = Catalog(Path(tmp) / "cat")
        for i in range(args.n):
            cat.put_bytes("bench", f"m{i}.src", blobs[i], kind="blob", member=f"m{i}")
        wf = parse_workflow({"name": "overhead", "stages": {
            "copy": {"stage": "bench_noop", "for_each": "x", "inputs": {"x": "dataset:blob?name=*.src"}}}}, "overhead.yaml")
        t0 = time.perf_counter()
        result = run_workflow(cat, wf, "bench", client=client)
        ours = time.perf_counter() - t0
        assert result.ran == args.n
        t0 = time.perf_counter()
        again = run_workflow(cat, wf, "bench", client=client)
        cached = time.perf_counter() - t0
        assert again.ran == 0 and again.cached == args.n
    n = args.n
    print_table(f"workflow overhead, {n} no-op tasks on 2 worker processes", ["runner", "total s", "ms per task"], [
        ["bare dask client.submit + gather", f"{bare:.2f}", f"{bare / n * 1000:.1f}"],
        ["pdbv run (fresh: every task runs)", f"{ours:.2f}", f"{ours / n * 1000:.1f}"],
        ["pdbv run (rerun: every task cached)", f"{cached:.2f}", f"{cached / n * 1000:.1f}"],
    ])
    print(f"pdbv overhead over bare dask: {(ours - bare) / n * 1000:.1f} ms per task "
          f"({ours / bare:.1f}x the bare time)")
    write_json(args.json, {"tasks": n, "bytes_per_task_mean": sum(map(len, blobs)) / n, "bare_dask_s": bare,
                           "pdbv_fresh_s": ours, "pdbv_cached_s": cached, "ratio_pdbv_over_bare": ours / bare})


if __name__ == "__main__":
    main()
