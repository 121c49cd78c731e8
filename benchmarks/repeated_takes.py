"""Repeated takes, simulated: every take of a folder performed again, as data to run the
other benchmarks on (``vocabulary_quality.py --data OUT``).

../shared/data has one take of each style and activity; data a vocabulary is checked on
often has several (the same performer repeating a style). Each take is written as it is
and ``--copies`` times more, each copy changed as a repetition would be, then segmented by
the product like any take (the copies are motions, not copied segments):

- its timing: played 0.9-1.1 times as fast, with a mild smooth warp on top, and 0-5 frames
  cropped at each end;
- its root placed up to 20 cm elsewhere on the floor;
- ``--variation amplitude`` (default): each rotation channel's excursion about its mean
  scaled by 1 + N(0, ``--amount``/100), and a slow drift (1 s smoothing) of 2 degrees RMS;
- ``--variation noise``: smooth noise (0.25 s smoothing) of ``--amount`` degrees RMS on every
  rotation channel, which also adds movement a repetition would not have.

The copies keep the take's label and style columns, so leave-one-style-out holds out all of
a style's takes at once. Seeded: the same folder and options write the same files.

    python benchmarks/repeated_takes.py --data ../shared/data --only bow bye byebye guide --out /tmp/rep
    python benchmarks/repeated_takes.py --only bow bye byebye guide --styles active angry childish \
        chimpira feminine giant happy --out /tmp/rep7   # the first 7 styles, 4 takes each
    python benchmarks/vocabulary_quality.py --data /tmp/rep --presets default
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import sys
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pdbv.ingest.bvh import read_bvh, write_bvh  # noqa: E402
from pdbv.ingest.skeletons import resolve_units, unit_scale  # noqa: E402

VARIATIONS = ("amplitude", "noise")


def _smooth_noise(rng: np.random.Generator, frames: int, channels: int, sigma: float) -> np.ndarray:
    """Unit-RMS Gaussian noise smoothed over ``sigma`` frames, shape (frames, channels)."""
    pad = int(4 * sigma) + 1
    noise = gaussian_filter1d(rng.normal(size=(frames + 2 * pad, channels)), sigma, axis=0)[pad:pad + frames]
    return noise / np.maximum(noise.std(axis=0, keepdims=True), 1e-12)


def repeat_values(values: np.ndarray, rotation: np.ndarray, root_position: np.ndarray, frame_time: float,
                  rng: np.random.Generator, variation: str = "amplitude", amount: float = 10.0,
                  units_per_metre: float = 100.0) -> np.ndarray:
    """One repetition of a take's BVH channel values (F, C) (degrees for the ``rotation``
    channels, a boolean mask (C,); ``root_position`` the root's three position channels)."""
    if variation not in VARIATIONS:
        raise ValueError(f"variation {variation!r}: one of {', '.join(VARIATIONS)}")
    n = len(values)
    unwrapped = values.copy()
    # Euler angles jump by 360 degrees at +-180; interpolating across a jump would spin the joint.
    unwrapped[:, rotation] = np.degrees(np.unwrap(np.radians(values[:, rotation]), axis=0))
    speed = rng.uniform(0.9, 1.1)
    u = np.linspace(0.0, 1.0, max(2, int(round(n / speed))))
    u = np.clip(u + 0.03 * np.sin(np.pi * u) * rng.uniform(-1.0, 1.0), 0.0, 1.0) * (n - 1)
    out = np.stack([np.interp(u, np.arange(n), unwrapped[:, c]) for c in range(values.shape[1])], axis=1)
    start, end = rng.integers(0, 6, 2)
    out = out[start:len(out) - end] if len(out) - start - end >= 2 else out
    rot = np.flatnonzero(rotation)
    if variation == "amplitude":
        mean = out[:, rot].mean(axis=0)
        out[:, rot] = mean + (1.0 + rng.normal(0.0, amount / 100.0, len(rot))) * (out[:, rot] - mean)
        out[:, rot] += 2.0 * _smooth_noise(rng, len(out), len(rot), 1.0 / frame_time)
    else:
        out[:, rot] += amount * _smooth_noise(rng, len(out), len(rot), 0.25 / frame_time)
    shift = np.zeros(3)
    shift[[0, 2]] = rng.uniform(-0.2, 0.2, 2) * units_per_metre
    out[:, root_position] += shift
    return out


def write_repeated(data: Path, out: Path, copies: int = 3, variation: str = "amplitude", amount: float = 10.0,
                   only: list[str] | None = None, label_column: str = "label", seed: int = 0,
                   styles: list[str] | None = None, style_column: str = "style") -> list[dict]:
    """Write every take of ``data`` listed in its MANIFEST.tsv (with ``only``, those labels;
    with ``styles``, those values of ``style_column``) and ``copies`` repetitions of each
    into ``out``, with a MANIFEST.tsv; returns its rows."""
    listing = data / "MANIFEST.tsv"
    if not listing.exists():
        raise SystemExit(f"{listing}: no manifest (columns path or file, and the label and style columns)")
    with open(listing, newline="") as f:
        rows = [dict(r) for r in csv.DictReader(f, delimiter="\t")]
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    written = []
    for row in rows:
        path = row.get("path") or row.get("file") or ""
        if not path.lower().endswith(".bvh") or (only and row.get(label_column) not in only) or (
                styles and row.get(style_column) not in styles):
            continue
        bvh = read_bvh(data / path)
        channels = [(j, c) for j, joint in enumerate(bvh.joints) for c in joint.channels]
        rotation = np.array(["rotation" in c.lower() for _, c in channels])
        root = [k for k, (j, c) in enumerate(channels) if j == 0 and "position" in c.lower()][:3]
        units = 1.0 / unit_scale(resolve_units("auto", [j.name for j in bvh.joints])[0])
        for copy in range(copies + 1):
            values = bvh.values if copy == 0 else repeat_values(bvh.values, rotation, np.array(root), bvh.frame_time,
                                                                rng, variation, amount, units)
            name = f"{Path(path).stem}_rep{copy}.bvh"
            write_bvh(dataclasses.replace(bvh, values=values), out / name)
            entry = {k: v for k, v in row.items() if k not in ("file", "bytes")}
            if "frames" in entry:
                entry["frames"] = str(len(values))
            written.append({**entry, "path": name, "copy": str(copy)})
    if not written:
        raise SystemExit(f"{listing}: no BVH takes" + (f" with {label_column} in {only}" if only else "")
                         + (f" with {style_column} in {styles}" if styles else ""))
    columns = ["path", *[k for k in written[0] if k not in ("path", "file")]]
    with open(out / "MANIFEST.tsv", "w", newline="") as f:
        writer = csv.DictWriter(f, columns, delimiter="\t", extrasaction="ignore")
        writer.writeheader()
        writer.writerows(written)
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=None, help="A folder of BVH files with a MANIFEST.tsv "
                                                                "(default: ../shared/data).")
    parser.add_argument("--out", type=Path, required=True, help="Where to write the takes and their MANIFEST.tsv.")
    parser.add_argument("--copies", type=int, default=3, help="Repetitions per take besides the take itself.")
    parser.add_argument("--variation", choices=VARIATIONS, default="amplitude")
    parser.add_argument("--amount", type=float, default=10.0,
                        help="amplitude: the scale's spread in percent; noise: degrees RMS.")
    parser.add_argument("--only", nargs="+", metavar="LABEL", help="Only takes with these labels.")
    parser.add_argument("--styles", nargs="+", metavar="STYLE", help="Only takes with these styles.")
    parser.add_argument("--label-column", default="label")
    parser.add_argument("--style-column", default="style")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.data is None:
        from _data import SHARED

        args.data = SHARED
    rows = write_repeated(args.data, args.out, args.copies, args.variation, args.amount, args.only,
                          args.label_column, args.seed, args.styles, args.style_column)
    print(f"{len(rows)} takes ({len(rows) // (args.copies + 1)} and {args.copies} repetitions of each) in {args.out}")


if __name__ == "__main__":
    main()
