"""Mutation fuzzing of the BVH reader on real files.

Run more cases than CI does: ``python tests/bvh_fuzz.py --cases 100000 --seed 7``.
A case passes when the reader either returns a consistent BvhFile or raises an
:class:`ingest.IngestError`; anything else (another exception type, a case slower than
``--hang-seconds``) is a bug.
"""

from __future__ import annotations

import argparse
import random
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pdbv.ingest import IngestError, format_bvh, parse_bvh, read_bvh  # noqa: E402

GARBAGE = [b"nan", b"inf", b"-", b"{", b"}", b"\x00", b"\xff\xfe", b"1e999", b"ROOT", b"JOINT x", b"End Site",
           b"CHANNELS 9", b"OFFSET", b"Frames: -1", b"MOTION", b"\t", b"\r", b"  ", b"1.2.3", b"0x1F", b"\xe2\x82\xac"]


def seed_texts(paths, frames: int = 25) -> list[bytes]:
    """Real files cut to a few frames (so each case is fast), written back as BVH."""
    texts = []
    for path in paths:
        bvh = read_bvh(path)
        bvh.values = bvh.values[:frames]
        texts.append(format_bvh(bvh))
        raw = Path(path).read_bytes()  # and the original bytes' head, as the exporter wrote them
        cut = raw.find(b"MOTION")
        texts.append(raw[: cut + raw[cut:].find(b"\n", raw[cut:].find(b"Frame Time")) + 1]
                     .replace(b"Frames: " + str(read_bvh(path).n_frames).encode(), b"Frames: 3")
                     + b"\n".join(raw[cut:].split(b"\n")[3:6]) + b"\n")
    return texts


def mutate(data: bytes, rng: random.Random) -> bytes:
    kind = rng.randrange(9)
    if kind == 0:  # truncate
        return data[: rng.randrange(len(data) + 1)]
    if kind == 1:  # flip bytes
        b = bytearray(data)
        for _ in range(rng.randint(1, 8)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        return bytes(b)
    lines = data.split(b"\n")
    i = rng.randrange(len(lines))
    if kind == 2:
        del lines[i]
    elif kind == 3:
        lines.insert(i, lines[rng.randrange(len(lines))])
    elif kind == 4:
        j = rng.randrange(len(lines))
        lines[i], lines[j] = lines[j], lines[i]
    elif kind == 5:  # replace a token with garbage
        tokens = lines[i].split(b" ")
        tokens[rng.randrange(len(tokens))] = rng.choice(GARBAGE)
        lines[i] = b" ".join(tokens)
    elif kind == 6:
        lines.insert(i, rng.choice(GARBAGE))
    elif kind == 7:  # drop a value from a data row
        tokens = lines[i].split()
        if tokens:
            del tokens[rng.randrange(len(tokens))]
        lines[i] = b" ".join(tokens)
    else:
        lines[i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 40)))
    return b"\n".join(lines)


def run_case(data: bytes) -> str:
    """Parse one mutated file; return 'ok' or 'error', raise on anything untyped."""
    try:
        bvh = parse_bvh(data, source="fuzz.bvh")
    except IngestError as exc:
        assert exc.source == "fuzz.bvh"
        return "error"
    assert bvh.values.shape == (bvh.n_frames, bvh.n_channels) and np.isfinite(bvh.values).all()
    return "ok"


def fuzz(paths, cases: int, seed: int, hang_seconds: float = 2.0) -> dict:
    rng = random.Random(seed)
    texts = seed_texts(paths)
    counts = {"ok": 0, "error": 0, "hangs": 0, "slowest_s": 0.0}
    for _ in range(cases):
        data = rng.choice(texts)
        for _ in range(rng.randint(1, 3)):
            data = mutate(data, rng) or data[:1]
        t0 = time.perf_counter()
        counts[run_case(data)] += 1
        elapsed = time.perf_counter() - t0
        counts["slowest_s"] = max(counts["slowest_s"], elapsed)
        counts["hangs"] += elapsed > hang_seconds
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--cases", type=int, default=20000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--hang-seconds", type=float, default=2.0, help="A case slower than this counts as a hang.")
    parser.add_argument("files", nargs="*", help="BVH files to mutate (default: the bundled samples)")
    args = parser.parse_args()
    from pdbv.ingest.samples import sample_paths

    t0 = time.perf_counter()
    counts = fuzz(args.files or sample_paths(), args.cases, args.seed, args.hang_seconds)
    print(f"{args.cases} cases in {time.perf_counter() - t0:.1f} s: {counts['ok']} parsed, "
          f"{counts['error']} typed errors, 0 other exceptions, {counts['hangs']} hangs "
          f"(slowest case {counts['slowest_s']:.3f} s)")
    sys.exit(1 if counts["hangs"] else 0)


if __name__ == "__main__":
    main()
