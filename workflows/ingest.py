"""``pdbv ingest``: source files into a dataset, one dask task per file.

The driver stores each file's bytes as an object (invisible until registered), then runs
the bundled ``ingest`` workflow over them with ``keep_going``: every file that parses is
committed as a ``bvh`` (or ``deepmimic``) source artifact plus its normalized ``motion``,
with lineage, in one transaction; a file that fails leaves nothing behind (its object is
removed if nothing references it) and is reported with its error.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from pdbv.catalog import ArtifactSpec, Catalog, CatalogError, sanitize_name, sha256_bytes
from pdbv.ingest import IngestError, labels_for, read_manifest

from .errors import WorkflowError
from .runner import Item, RunResult, run_workflow
from .spec import load_workflow

SOURCE_SUFFIXES = {".bvh": "bvh", ".txt": "deepmimic", ".json": "deepmimic", ".seg": "seg",
                   ".mcap": "capture-session"}
# Body-worn sensor sessions are Parquet files named *.sensors.parquet (ingest.sensor_session).
SENSOR_SUFFIX = ".sensors.parquet"
MEDIA_TYPES = {"bvh": "text/plain; format=bvh", "deepmimic": "application/json; format=deepmimic",
               "seg": "text/plain; format=seg", "capture-session": "application/x-mcap; profile=pdbv.session",
               "sensor-session": "application/vnd.apache.parquet; profile=pdbv.sensor_session"}
# Which bundled workflow ingests a source kind, and its output to report.
WORKFLOWS = {"bvh": ("ingest", "motion"), "deepmimic": ("ingest", "motion"),
             "capture-session": ("ingest-session", "calibration"), "sensor-session": ("ingest-sensors", "readings")}
NAME_SUFFIX = {"capture-session": "mcap", "sensor-session": "parquet"}


@dataclass
class IngestReport:
    """Which files were ingested (as which artifacts) and which failed, and why."""

    result: RunResult | None
    ingested: list = field(default_factory=list)  # (path, motion ref, cached)
    failed: list = field(default_factory=list)    # (path, error)
    manifests: list = field(default_factory=list)  # the MANIFEST.tsv files labels came from


def collect_sources(paths: Sequence[str | os.PathLike], *, follow_links: bool = False,
                    skipped: list | None = None) -> list[tuple[Path, str]]:
    """Files to ingest with their kinds: given files, and folders searched recursively.

    In folders, ``*.bvh``, ``*.seg``, ``*.mcap`` (capture sessions) and ``*.sensors.parquet``
    (body-worn sensor sessions) files are taken, and
    ``humanoid3d_*.txt`` (DeepMimic clips); a file named explicitly is taken by its suffix.
    A symbolic link in a folder that leads out of that folder is not followed unless
    ``follow_links``; such links are appended to ``skipped`` as ``(path, reason)``.
    """
    out: list[tuple[Path, str]] = []
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            root = path.resolve()
            for p in sorted(path.rglob("*")):
                if p.name.lower().endswith(SENSOR_SUFFIX):
                    kind = "sensor-session"
                elif p.suffix.lower() in (".bvh", ".seg", ".mcap"):
                    kind = SOURCE_SUFFIXES[p.suffix.lower()]
                elif p.suffix.lower() == ".txt" and p.name.startswith("humanoid3d_"):
                    kind = "deepmimic"
                else:
                    continue
                if p.is_symlink() and not follow_links and not p.resolve().is_relative_to(root):
                    if skipped is not None:
                        skipped.append((str(p), "a symbolic link out of the folder: not followed "
                                                 "(pass --follow-links to ingest what it points to)"))
                    continue
                if p.is_file():
                    out.append((p, kind))
        elif path.is_file():
            kind = "sensor-session" if path.name.lower().endswith(SENSOR_SUFFIX) else \
                SOURCE_SUFFIXES.get(path.suffix.lower())
            if kind is None:
                raise WorkflowError(f"{path}: not a source file pdbv ingests (.bvh, .seg, .mcap capture sessions, "
                                    "*.sensors.parquet sensor sessions, DeepMimic .txt/.json)")
            out.append((path, kind))
        else:
            raise WorkflowError(f"{path}: no such file or folder")
    if not out and not skipped:
        raise WorkflowError("no source files found in " + ", ".join(map(str, paths)))
    return out


# A member name leaves room for the longest artifact suffix a workflow adds
# (".imitate-pinned.rollout" and the like) within the catalog's 200 characters.
MAX_MEMBER_LENGTH = 120


def member_name(text: str) -> str:
    """A valid member name from a file stem: sanitized, no trailing dot (``take1.`` would make
    ``take1..bvh``), and shortened with a hash of the whole stem when too long."""
    name = sanitize_name(text).rstrip(".+-") or "_"
    if len(name) > MAX_MEMBER_LENGTH:
        name = f"{name[:MAX_MEMBER_LENGTH - 9].rstrip('.+-')}-{sha256_bytes(text.encode())[:8]}"
    return name


def member_names(files: Sequence[Path]) -> list[str]:
    """A unique, valid member name per file: its stem, prefixed with its folder on a clash."""
    stems = [member_name(p.stem) for p in files]
    names = []
    for p, stem in zip(files, stems, strict=True):
        if stems.count(stem) > 1:
            stem = member_name(f"{p.parent.name}-{p.stem}")
        names.append(stem)
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise WorkflowError(f"files map to the same member name(s) {dupes}: rename them or ingest separately")
    return names


MANIFEST_NAME = "MANIFEST.tsv"


def manifest_for(path: str | os.PathLike) -> Path | None:
    """The ``MANIFEST.tsv`` that labels a file: in its own folder, else the nearest of the two
    folders above it (a manifest beside the files, or beside their folder)."""
    folder = Path(path).resolve().parent
    for candidate_dir in [folder, *folder.parents][:3]:
        candidate = candidate_dir / MANIFEST_NAME
        if candidate.is_file():
            return candidate
    return None


def ingest_paths(cat: Catalog, paths: Sequence[str | os.PathLike], dataset: str, *,
                 overrides: Sequence[str] = (), manifest: str | os.PathLike | None = None,
                 client=None, scheduler: str | None = None, workers: int | None = None,
                 progress=None, dry_run: bool = False, follow_links: bool = False,
                 auto_manifests: bool = False) -> IngestReport:
    """Ingest files and folders into ``dataset`` (see the module docstring).

    ``overrides`` are ``motion.param=value`` settings of the ingest workflow's
    ``normalize_source`` stage (units, frame_rate, dofs, joints, global_motion, canonical).
    Every file gets its own outcome: one that cannot be named, read, stored or parsed is in
    ``failed`` with its reason, leaves nothing behind, and the others go on.

    Labels come from ``manifest`` for every file when it is given; otherwise, with
    ``auto_manifests``, each file takes the ``MANIFEST.tsv`` of its own folder (see
    :func:`manifest_for`), so folders ingested together keep their own labels.
    """
    load_workflow("ingest", overrides)  # bad --set values fail before anything is stored
    report = IngestReport(None)
    collected = collect_sources(paths, follow_links=follow_links, skipped=report.failed)
    seg_files = [p for p, kind in collected if kind == "seg"]
    sources = [(p, kind) for p, kind in collected if kind != "seg"]
    seg_ok, seg_failed = _ingest_seg_files(cat, seg_files, dataset, dry_run)
    report.ingested.extend(seg_ok)
    report.failed.extend(seg_failed)
    if not sources:
        return report
    names = dict(zip([p for p, _ in sources], member_names([p for p, _ in sources]), strict=True))
    manifests: dict[Path, dict] = {}

    def labels_of(path: Path) -> dict:
        found = Path(manifest) if manifest else manifest_for(path) if auto_manifests else None
        if found is None:
            return {}
        if found not in manifests:
            manifests[found] = read_manifest(found)
        return labels_for(manifests[found], path)
    for wf_name in dict.fromkeys(WORKFLOWS[kind][0] for _, kind in sources):
        group = [(p, kind) for p, kind in sources if WORKFLOWS[kind][0] == wf_name]
        wf = load_workflow(wf_name, overrides if wf_name == "ingest" else ())
        items = []
        for path, kind in group:
            try:
                items.append(_source_item(cat, path, kind, names[path], dataset, labels_of(path), dry_run))
            except (CatalogError, OSError, IngestError) as exc:  # unnamable, unreadable, or the store refused it
                report.failed.append((str(path), f"{type(exc).__name__}: {exc}"))
        if not items:
            continue
        try:
            result = run_workflow(cat, wf, dataset, files=items, client=client, scheduler=scheduler,
                                  workers=workers, dry_run=dry_run, keep_going=True, progress=progress,
                                  run_parameters={"paths": [str(p) for p in paths], "overrides": list(overrides)})
        except CatalogError as exc:  # the catalog itself cannot be written (read-only, disk full)
            if not dry_run:
                _discard(cat, items)
            report.failed.extend((i.metadata["source_path"], f"{type(exc).__name__}: {exc}") for i in items)
            continue
        report.result = result
        by_member = {i.member: i for i in items}
        for slot in result.slots:
            item = by_member[slot.member]
            path = item.metadata["source_path"]
            if slot.status in ("done", "cached"):
                art = slot.outputs[WORKFLOWS[item.kind][1]].artifact
                report.ingested.append((path, art.ref if art else None, slot.status == "cached" or not slot.new))
            elif slot.status == "failed":
                report.failed.append((path, slot.error))
        if not dry_run:
            _discard(cat, items)
    report.manifests = sorted(manifests)
    return report


def _discard(cat: Catalog, items: Sequence[Item]) -> None:
    """Remove the stored bytes of sources that were not registered (best effort: a catalog
    that cannot be written at all leaves them to ``pdbv catalog gc``)."""
    with contextlib.suppress(CatalogError):
        cat.discard_unreferenced(i.digest for i in items if i.artifact is None)


def _source_item(cat: Catalog, path: Path, kind: str, member: str, dataset: str, file_labels: dict,
                 dry_run: bool) -> Item:
    """A source file as a pending artifact: its bytes stored, registered only if its task succeeds."""
    meta = {"source_path": str(path), "file_name": path.name}
    if file_labels:
        meta["labels"] = file_labels
        meta.update({k: v for k, v in file_labels.items() if k not in meta})
    if dry_run:
        from pdbv.catalog import sha256_file

        digest, size = sha256_file(path), path.stat().st_size
    else:
        digest, size = cat.objects.put_file(path)
    name = f"{member}.{NAME_SUFFIX.get(kind, kind)}"
    spec = ArtifactSpec(dataset=dataset, name=name, kind=kind, digest=digest, size=size,
                        media_type=MEDIA_TYPES[kind], member=member, metadata=meta,
                        producer="pdbv ingest", key=f"source:{member}")
    return Item(member, kind, digest, size, name, meta, pending=spec)


def _ingest_seg_files(cat: Catalog, files: Sequence[Path], dataset: str, dry_run: bool) -> tuple[list, list]:
    """Validate and register manual segmentation files as ``<member>.seg`` artifacts (their
    member is the file stem, which should be the stem of the motion they segment)."""
    from pdbv.ingest import IngestError, parse_seg

    ingested, failed = [], []
    for path, member in zip(files, member_names(files), strict=True):
        try:
            data = path.read_bytes()
            segments = parse_seg(data, source=str(path))
            if dry_run:
                ingested.append((str(path), None, False))
                continue
            art = cat.put_bytes(dataset, f"{member}.seg", data, kind="seg", media_type=MEDIA_TYPES["seg"],
                                member=member, producer="pdbv ingest",
                                metadata={"source_path": str(path), "segments": len(segments)})
        except (IngestError, CatalogError, OSError) as exc:
            failed.append((str(path), f"{type(exc).__name__}: {exc}"))
            continue
        ingested.append((str(path), art.ref, not art.new))
    return ingested, failed
