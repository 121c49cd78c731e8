"""Sidecar manifests: a TSV or CSV table of labels per file.

The first row names the columns; one column, ``path`` (or ``file``), gives each file's path
relative to the manifest's folder (or a bare file name). The other columns (for example
``label``, ``style``, ``source``, ``license`` in ``shared/data/MANIFEST.tsv``) become the
file's labels, kept as artifact metadata and queryable.
"""

from __future__ import annotations

import csv
import io
import os

from .errors import ManifestError


def read_manifest(path: str | os.PathLike) -> dict[str, dict]:
    """Map each listed file (absolute path and bare name) to its labels."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            raw = f.read()
        text = raw.decode("utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ManifestError(f"cannot read manifest: {exc}", source=path) from None
    delimiter = "\t" if path.endswith((".tsv", ".tab")) or "\t" in text.split("\n", 1)[0] else ","
    rows = list(csv.reader(io.StringIO(text), delimiter=delimiter))
    if not rows:
        raise ManifestError("empty manifest", source=path, line=1)
    header = [h.strip() for h in rows[0]]
    key = next((h for h in ("path", "file", "filename") if h in header), None)
    if key is None:
        raise ManifestError("manifest needs a 'path' column", source=path, line=1)
    base = os.path.dirname(os.path.abspath(path))
    out: dict[str, dict] = {}
    for lineno, row in enumerate(rows[1:], 2):
        if not any(cell.strip() for cell in row):
            continue
        if len(row) != len(header):
            raise ManifestError(f"expected {len(header)} columns, found {len(row)}", source=path, line=lineno)
        record = dict(zip(header, (c.strip() for c in row), strict=True))
        rel = record.pop(key)
        labels = {k: _typed(v) for k, v in record.items() if k}
        out[os.path.normpath(os.path.join(base, rel))] = labels
        out.setdefault(os.path.basename(rel), labels)
    return out


def _typed(value: str):
    for cast in (int, float):
        try:
            return cast(value)
        except ValueError:
            pass
    return value


def labels_for(manifest: dict[str, dict], path: str | os.PathLike) -> dict:
    """The labels of ``path`` in a manifest (by absolute path, else by bare name)."""
    path = os.path.abspath(os.fspath(path))
    return dict(manifest.get(os.path.normpath(path)) or manifest.get(os.path.basename(path)) or {})
