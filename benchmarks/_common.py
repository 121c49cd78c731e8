"""Helpers shared by the benchmark scripts: timing and the table they print."""

from __future__ import annotations

import time
from collections.abc import Callable


def best_of(fn: Callable[[], object], repeats: int = 3) -> float:
    """The fastest of ``repeats`` wall-clock runs of ``fn``, seconds."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def print_table(title: str, header: list[str], rows: list[list]) -> None:
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows, strict=True)]
    print(f"\n{title}")
    print("  ".join(str(h).ljust(w) for h, w in zip(header, widths, strict=True)))
    print("  ".join("-" * w for w in widths))
    for r in rows:
        print("  ".join(str(x).ljust(w) for x, w in zip(r, widths, strict=True)))


def add_data_and_json_arguments(parser, data_help: str) -> None:
    """The two options every benchmark takes: ``--data DIR`` (any folder of the right files,
    with its MANIFEST.tsv where labels matter) and ``--json OUT`` (the figures, for programs)."""
    parser.add_argument("--data", metavar="DIR", help=data_help)
    parser.add_argument("--json", metavar="OUT", help="Also write the figures to this JSON file.")


def write_json(path: str | None, result: dict) -> None:
    """Write ``result`` (plain data) to ``path`` if one was given."""
    if path:
        import json

        with open(path, "w", encoding="utf-8") as f:
            json.dump(result, f, indent=2, sort_keys=True, default=str)
            f.write("\n")
        print(f"\nwrote {path}")
