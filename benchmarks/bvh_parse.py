"""BVH parsing throughput: pdbv against bvhio, pybvh and np.loadtxt, on the same file, in one run.

The input is generated: the hierarchy of the bundled CMU take 131_01 (31 joints, 96
channels) with 20,000 frames at 120 fps of smooth random motion, 6 decimals (~20 MB); or,
with ``--data DIR``, every ``.bvh`` file under DIR (times summed over the files).

    python benchmarks/bvh_parse.py [--frames 20000] [--repeats 3] [--data DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from _common import add_data_and_json_arguments, best_of, print_table, write_json  # noqa: E402

from pdbv.ingest import bvh_to_motion, format_bvh, parse_bvh, read_bvh  # noqa: E402
from pdbv.ingest.samples import sample_paths  # noqa: E402


def make_file(path: Path, frames: int) -> None:
    template = read_bvh(sample_paths()[0])  # 131_01: the classic CMU 31-joint skeleton
    rng = np.random.default_rng(0)
    steps = rng.normal(0, 0.5, (frames, template.n_channels))
    template.values = np.cumsum(steps, axis=0) + rng.uniform(-90, 90, template.n_channels)
    template.frame_rate, template.frame_rate_snapped = 120.0, True
    path.write_bytes(format_bvh(template, precision=6))


def motion_block(data: bytes) -> bytes:
    start = data.index(b"Frame Time")
    return data[data.index(b"\n", start) + 1:]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=3)
    add_data_and_json_arguments(parser, "A folder of .bvh files to read instead of the generated one.")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.data:
            paths = sorted(Path(args.data).rglob("*.bvh"))
            if not paths:
                raise SystemExit(f"no .bvh files under {args.data}")
        else:
            paths = [Path(tmp) / "cmu_like.bvh"]
            make_file(paths[0], args.frames)
        mb = sum(p.stat().st_size for p in paths) / 1e6
        print(f"input: {len(paths)} file(s), {mb:.1f} MB" + ("" if args.data else f", {args.frames} frames, 96 channels"))

        def ours_raw(path):
            return parse_bvh(path.read_bytes(), str(path))

        def ours_full(path):
            return bvh_to_motion(parse_bvh(path.read_bytes(), str(path))).joint_positions()

        def loadtxt(path):
            import io

            return np.loadtxt(io.BytesIO(motion_block(path.read_bytes())))

        contenders = [("pdbv parse_bvh (raw channel array)", ours_raw),
                      ("pdbv full normalization (quaternion Motion + FK)", ours_full),
                      ("np.loadtxt on the MOTION block", loadtxt)]
        try:
            import pybvh

            contenders.append(("pybvh read_bvh_file", pybvh.read_bvh_file))
        except ImportError:
            print("pybvh not installed (scripts/setup --dev installs it); skipped")
        try:
            import bvhio

            contenders.append(("bvhio readAsBvh", lambda path: bvhio.readAsBvh(str(path))))
        except ImportError:
            print("bvhio not installed (scripts/setup --dev installs it); skipped")
        if not args.data:
            assert ours_raw(paths[0]).values.shape == (args.frames, 96)
        times, failed = {}, {}
        for name, fn in contenders:
            total = 0.0
            for path in paths:
                try:
                    total += best_of(lambda fn=fn, path=path: fn(path), args.repeats if "bvhio" not in name else 1)
                except Exception as exc:  # a peer that cannot read a real file: say so, go on
                    failed.setdefault(name, []).append(f"{path.name}: {type(exc).__name__}")
            times[name] = total
    raw = times[contenders[0][0]]
    rows = [[name, f"{len(paths) - len(failed.get(name, []))}/{len(paths)}", f"{t:.3f}", f"{mb / t:.1f}",
             f"{t / raw:.2f}"] for name, t in times.items()]
    print_table("BVH parse (best of runs; ratio = time / pdbv raw time; MB/s over all files, so a reader "
                "that fails on some reads fewer)", ["reader", "files read", "seconds", "MB/s", "x pdbv raw"], rows)
    for name, errors in failed.items():
        print(f"{name} failed on {len(errors)} file(s) (not timed): {', '.join(errors[:5])}")
    write_json(args.json, {"files": len(paths), "megabytes": mb, "seconds": times,
                           "megabytes_per_second": {k: mb / v for k, v in times.items() if v > 0},
                           "peer_failures": failed})


if __name__ == "__main__":
    main()
