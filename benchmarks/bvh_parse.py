"""BVH parsing throughput: pdbv against bvhio, pybvh and np.loadtxt, on the same file, in one run.

The input is generated: the hierarchy of the bundled CMU take 131_01 (31 joints, 96
channels) with 20,000 frames at 120 fps of smooth random motion, 6 decimals (~19.5 MB).

    python benchmarks/bvh_parse.py [--frames 20000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from _common import best_of, print_table  # noqa: E402

from ingest import bvh_to_motion, format_bvh, parse_bvh, read_bvh  # noqa: E402
from ingest.samples import sample_paths  # noqa: E402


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
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cmu_like.bvh"
        make_file(path, args.frames)
        data = path.read_bytes()
        mb = len(data) / 1e6
        print(f"input: {path.name}, {args.frames} frames, 96 channels, {mb:.1f} MB")

        def ours_raw():
            return parse_bvh(path.read_bytes(), str(path))

        def ours_full():
            m = bvh_to_motion(parse_bvh(path.read_bytes(), str(path)))
            return m.joint_positions()

        def loadtxt():
            import io

            return np.loadtxt(io.BytesIO(motion_block(path.read_bytes())))

        contenders = [("pdbv parse_bvh (raw channel array)", ours_raw),
                      ("pdbv full normalization (quaternion Motion + FK)", ours_full),
                      ("np.loadtxt on the MOTION block", loadtxt)]
        try:
            import pybvh

            contenders.append(("pybvh read_bvh_file", lambda: pybvh.read_bvh_file(path)))
        except ImportError:
            print("pybvh not installed (scripts/setup --dev installs it); skipped")
        try:
            import bvhio

            contenders.append(("bvhio readAsBvh", lambda: bvhio.readAsBvh(str(path))))
        except ImportError:
            print("bvhio not installed (scripts/setup --dev installs it); skipped")
        check = ours_raw().values
        assert check.shape == (args.frames, 96)
        times = {name: best_of(fn, args.repeats if "bvhio" not in name else 1) for name, fn in contenders}
    raw = times[contenders[0][0]]
    rows = [[name, f"{t:.3f}", f"{mb / t:.1f}", f"{t / raw:.2f}"] for name, t in times.items()]
    print_table("BVH parse (best of runs; ratio = time / pdbv raw time)", ["reader", "seconds", "MB/s", "x pdbv raw"], rows)


if __name__ == "__main__":
    main()
