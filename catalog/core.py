"""The catalog: versioned, immutable artifacts with lineage, runs and tags.

Metadata is SQLite in WAL mode; every write is one ``BEGIN IMMEDIATE`` transaction with a
busy timeout, so concurrent writers (processes) serialize instead of failing or losing
versions. Object bytes live in an :class:`~catalog.objects.ObjectStore`. An artifact row is
inserted only after its object is stored, so a reader never sees an artifact without bytes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import socket
import sqlite3
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, BinaryIO

from ._schema import SCHEMA, SCHEMA_VERSION
from .errors import (
    CatalogError,
    CorruptObjectError,
    IntegrityError,
    InvalidReferenceError,
    NotFoundError,
    StorageError,
)
from .media import OCTET, PARQUET
from .names import validate_key, validate_name, validate_tag
from .objects import GC_GRACE_S, ObjectStore, open_object_store, sha256_bytes

DB_FILE = "catalog.sqlite"
BUSY_TIMEOUT_S = 60.0
# A local object store inside the catalog folder is recorded relative to it, so a copied or
# moved catalog keeps using (and collecting) its own objects, never the original's.
DEFAULT_OBJECTS = "objects"
MAX_VERSION_DIGITS = 18  # SQLite integers are 64-bit
# A running run's driver writes a heartbeat this often; one silent for HEARTBEAT_STALE_S is
# abandoned (its process was killed or its machine lost).
HEARTBEAT_S = 10.0
HEARTBEAT_STALE_S = 60.0


def utcnow() -> str:
    """The current time as an ISO-8601 UTC string with microseconds."""
    return datetime.now(timezone.utc).isoformat(timespec="microseconds")


def canonical_json(value: Any) -> str:
    """JSON with sorted keys and no spaces: equal values give equal strings (and hashes)."""
    try:
        return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise CatalogError(f"value is not plain JSON data: {exc}") from None


@dataclass(frozen=True, slots=True)
class Artifact:
    """One immutable version of an artifact, as recorded in the catalog."""

    id: int
    dataset: str
    name: str
    version: int
    kind: str
    media_type: str
    size: int
    digest: str
    member: str | None
    parameters: dict
    producer: str | None
    code_version: str | None
    run_id: int | None
    created: str
    metadata: dict
    # True on the artifact returned by the commit that created this version; False when the
    # commit found an identical version already recorded. Not stored.
    new: bool = field(default=False, compare=False)

    @property
    def ref(self) -> str:
        """The artifact's exact reference, ``dataset/name@version``."""
        return f"{self.dataset}/{self.name}@{self.version}"

    def to_dict(self) -> dict:
        d = {f: getattr(self, f) for f in self.__dataclass_fields__}
        d["ref"] = self.ref
        return d


@dataclass
class ArtifactSpec:
    """An artifact to register: plain data, as a dask task returns it.

    ``parents`` holds ``(parent, role)`` pairs where ``parent`` is an artifact id, an
    :class:`Artifact`, or the ``key`` of another spec committed in the same batch.
    """

    dataset: str
    name: str
    kind: str
    digest: str
    size: int
    media_type: str = OCTET
    member: str | None = None
    parameters: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    producer: str | None = None
    code_version: str | None = None
    parents: list = field(default_factory=list)
    key: str | None = None


@dataclass
class VerifyReport:
    """What :meth:`Catalog.verify` found."""

    checked: int = 0
    missing: list = field(default_factory=list)
    corrupt: list = field(default_factory=list)
    stale_temporaries: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.missing and not self.corrupt


@dataclass
class GcReport:
    """What :meth:`Catalog.gc` removed, or would remove in a dry run."""

    dry_run: bool
    unreferenced: list = field(default_factory=list)
    bytes: int = 0
    temporaries: list = field(default_factory=list)


_ARTIFACT_COLUMNS = (
    "a.id, d.name, a.name, a.version, a.kind, a.media_type, a.size, a.digest, a.member, "
    "a.parameters, a.producer, a.code_version, a.run_id, a.created, a.metadata"
)


def _loads(text: str) -> dict:
    return {} if text == "{}" else json.loads(text)


def _artifact(row: Sequence) -> Artifact:
    return Artifact(row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7], row[8],
                    _loads(row[9]), row[10], row[11], row[12], row[13], _loads(row[14]))


def _artifacts(rows: Sequence[Sequence]) -> list[Artifact]:
    """Many rows at once: one JSON parse for all their parameters and metadata (the
    per-call cost of json.loads dominated listing 10,000 artifacts)."""
    if not rows:
        return []
    params = json.loads("[" + ",".join(r[9] for r in rows) + "]")
    metas = json.loads("[" + ",".join(r[14] for r in rows) + "]")
    return [Artifact(r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], p, r[10], r[11], r[12], r[13], m)
            for r, p, m in zip(rows, params, metas, strict=True)]


def parse_ref(ref: str) -> tuple[str, str, int | str | None]:
    """Split ``dataset/name[@version|@tag]`` into ``(dataset, name, version-or-tag-or-None)``."""
    if not isinstance(ref, str) or ref.count("/") != 1:
        raise InvalidReferenceError(f"not a reference {ref!r}: expected dataset/name[@version|@tag]")
    dataset, rest = ref.split("/")
    name, _, selector = rest.partition("@")
    validate_name(dataset, "dataset")
    validate_name(name, "artifact")
    if not selector and "@" in rest:
        raise InvalidReferenceError(f"empty version or tag after '@' in {ref!r}")
    if not selector:
        return dataset, name, None
    if selector.isdigit():
        if len(selector.lstrip("0")) > MAX_VERSION_DIGITS:
            raise InvalidReferenceError(f"version {selector[:30]}... in {ref[:80]!r} is out of range")
        return dataset, name, int(selector)
    return dataset, name, validate_tag(selector)


class Catalog:
    """A catalog rooted at a local directory; objects there or at any fsspec URL.

    Parameters
    ----------
    root : path
        Directory holding ``catalog.sqlite`` (and ``objects/`` by default). Never on NFS:
        SQLite locking is not reliable there.
    objects : str, optional
        Object store location for a new catalog (a path or fsspec URL). Recorded in the
        catalog, so later opens find it; a different value for an existing catalog is an error.
    create : bool
        Create the catalog if it does not exist (otherwise :class:`NotFoundError`).
    """

    def __init__(self, root: str | os.PathLike, *, objects: str | None = None, create: bool = True):
        text = os.fspath(root)
        if text.startswith("file://"):
            text = text[len("file://"):]
        elif "://" in text:
            raise CatalogError(
                f"catalog metadata must be on a local disk, got {text!r}; "
                "put objects on a shared store with objects=URL instead"
            )
        self.root = Path(text).resolve()
        db_path = self.root / DB_FILE
        if not db_path.exists():
            if not create:
                raise NotFoundError(f"no catalog at {self.root} (run `pdbv catalog init`)")
            try:
                self.root.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise StorageError(f"cannot create catalog {self.root}: {exc.strerror or exc}") from None
        try:
            self._db = sqlite3.connect(db_path, timeout=BUSY_TIMEOUT_S, isolation_level=None)
            self._db.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
            self._db.execute("PRAGMA journal_mode = WAL")
            self._db.execute("PRAGMA synchronous = NORMAL")
            self._db.execute("PRAGMA foreign_keys = ON")
        except sqlite3.Error as exc:
            hint = " (the catalog's folder is read-only: WAL mode needs to write beside the database)" \
                if not os.access(self.root, os.W_OK) or _read_only_mount(self.root) else ""
            raise StorageError(f"cannot open catalog {db_path}: {exc}{hint}") from None
        # executescript() would commit on its own; run the schema inside our transaction.
        with self._write() as cur:
            _migrate(cur)
            for statement in SCHEMA.split(";"):
                if statement.strip():
                    cur.execute(statement)
            row = cur.execute("SELECT value FROM config WHERE key = 'objects'").fetchone()
            requested = self._objects_setting(objects) if objects is not None else None
            if row is None:
                stored = requested or DEFAULT_OBJECTS
                cur.execute("INSERT INTO config VALUES ('objects', ?)", (stored,))
                cur.execute(
                    "INSERT INTO config VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),)
                )
            else:
                stored = row[0]
                if stored == str(self.root / DEFAULT_OBJECTS):  # written by pdbv before 0.2
                    stored = DEFAULT_OBJECTS
                    cur.execute("UPDATE config SET value = ? WHERE key = 'objects'", (stored,))
                if requested is not None and requested != stored:
                    raise CatalogError(
                        f"catalog {self.root} keeps its objects at {stored!r}, not {objects!r}"
                    )
            # Opened inside the transaction: a store that cannot serve (memory://) is refused
            # before it is recorded.
            self.objects_url = self._objects_location(stored)
            self.objects: ObjectStore = open_object_store(self.objects_url)
        self._dataset_ids: dict[str, int] = {}

    def _objects_setting(self, objects: str) -> str:
        """How an objects location is recorded: relative when it is inside the catalog."""
        text = os.fspath(objects)
        if "://" in text and not text.startswith("file://"):
            return text
        path = Path(text[len("file://"):] if text.startswith("file://") else text)
        path = (self.root / path if not path.is_absolute() else path).resolve()
        try:
            return path.relative_to(self.root).as_posix()
        except ValueError:
            return str(path)

    def _objects_location(self, stored: str) -> str:
        if "://" in stored or os.path.isabs(stored):
            return stored
        return str(self.root / stored)

    # -- plumbing -------------------------------------------------------------------------

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> Catalog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Catalog({str(self.root)!r}, objects={self.objects_url!r})"

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Cursor]:
        cur = self._db.cursor()
        deadline = time.monotonic() + BUSY_TIMEOUT_S
        while True:
            try:
                cur.execute("BEGIN IMMEDIATE")
                break
            except sqlite3.OperationalError as exc:
                if "locked" not in str(exc) or time.monotonic() > deadline:
                    raise self._storage_error(exc) from None
                time.sleep(0.01)
        try:
            yield cur
        except sqlite3.OperationalError as exc:
            with contextlib.suppress(sqlite3.Error):
                cur.execute("ROLLBACK")
            raise self._storage_error(exc) from None
        except BaseException:
            with contextlib.suppress(sqlite3.Error):
                cur.execute("ROLLBACK")
            raise
        else:
            try:
                cur.execute("COMMIT")
            except sqlite3.OperationalError as exc:
                with contextlib.suppress(sqlite3.Error):
                    cur.execute("ROLLBACK")
                raise self._storage_error(exc) from None

    def _storage_error(self, exc: sqlite3.Error) -> CatalogError:
        """SQLite's own failures (disk full, read-only file, busy past the timeout) as one
        typed error naming the catalog."""
        return StorageError(f"cannot write to catalog {self.root / DB_FILE}: {exc}")

    def _read(self, sql: str, params: Sequence = ()) -> list[tuple]:
        return self._db.execute(sql, params).fetchall()

    def _dataset_id(self, name: str, cur: sqlite3.Cursor | None = None, create: bool = False) -> int:
        validate_name(name, "dataset")
        if name in self._dataset_ids:
            return self._dataset_ids[name]
        ex = cur or self._db
        row = ex.execute("SELECT id FROM datasets WHERE name = ?", (name,)).fetchone()
        if row is None:
            if not create:
                raise NotFoundError(f"no dataset {name!r} in catalog {self.root}")
            ex.execute(
                "INSERT OR IGNORE INTO datasets (name, created) VALUES (?, ?)", (name, utcnow())
            )
            row = ex.execute("SELECT id FROM datasets WHERE name = ?", (name,)).fetchone()
        self._dataset_ids[name] = row[0]
        return row[0]

    # -- datasets -------------------------------------------------------------------------

    def create_dataset(self, name: str, description: str = "") -> str:
        """Create dataset ``name`` if it does not exist; return its name."""
        with self._write() as cur:
            self._dataset_id(name, cur, create=True)
            if description:
                cur.execute("UPDATE datasets SET description = ? WHERE name = ?", (description, name))
        return name

    def datasets(self) -> list[dict]:
        """Every dataset with its artifact count."""
        rows = self._read(
            "SELECT d.name, d.description, d.created, COUNT(a.id) FROM datasets d "
            "LEFT JOIN artifacts a ON a.dataset_id = d.id GROUP BY d.id ORDER BY d.name"
        )
        return [dict(name=r[0], description=r[1], created=r[2], artifacts=r[3]) for r in rows]

    # -- writing --------------------------------------------------------------------------

    def put_bytes(self, dataset: str, name: str, data: bytes, *, kind: str, **meta) -> Artifact:
        """Store ``data`` as a new version of ``dataset/name`` (or return the identical one).

        Keyword arguments are those of :class:`ArtifactSpec` (``media_type``, ``parents``,
        ``parameters``, ``producer``, ``code_version``, ``metadata``, ``member``).
        """
        self._check_spec_names(dataset, name, kind)
        digest, size = self.objects.put_bytes(bytes(data))
        return self.register(ArtifactSpec(dataset, name, kind, digest, size, **meta))

    def put_file(self, dataset: str, name: str, path: str | os.PathLike, *, kind: str, **meta) -> Artifact:
        """Store a local file's bytes as a new version of ``dataset/name``."""
        self._check_spec_names(dataset, name, kind)
        digest, size = self.objects.put_file(path)
        return self.register(ArtifactSpec(dataset, name, kind, digest, size, **meta))

    def put_table(self, dataset: str, name: str, table, *, kind: str, **meta) -> Artifact:
        """Store a :class:`pyarrow.Table` as Parquet (zstd) under ``dataset/name``."""
        meta.setdefault("media_type", PARQUET)
        return self.put_bytes(dataset, name, table_to_parquet_bytes(table), kind=kind, **meta)

    @staticmethod
    def _check_spec_names(dataset: str, name: str, kind: str) -> None:
        validate_name(dataset, "dataset")
        validate_name(name, "artifact")
        validate_name(kind, "kind")

    def register(self, spec: ArtifactSpec) -> Artifact:
        """Record an artifact whose object is already in the store."""
        return self.commit([spec])[0]

    def commit(
        self,
        specs: Sequence[ArtifactSpec],
        *,
        run_id: int | None = None,
        task: Mapping | None = None,
        task_outputs: Mapping[str, int] | None = None,
    ) -> list[Artifact]:
        """Register several artifacts (and optionally a task record) in one transaction.

        Parameters
        ----------
        specs : sequence of ArtifactSpec
            In order; a spec may name an earlier spec's ``key`` as a parent.
        run_id : int, optional
            The run that produced them (recorded on each artifact).
        task : mapping, optional
            A task record (``stage``, ``member``, ``task_key``, ``status``, ``started``,
            ``ended``, ``seconds``, optionally ``worker``) inserted in the same transaction.
        task_outputs : mapping of str to int, optional
            Output name -> index into ``specs``: memoizes ``task["task_key"]``.
        """
        for spec in specs:
            self._check_spec_names(spec.dataset, spec.name, spec.kind)
            if spec.member is not None:
                validate_name(spec.member, "member")
        out: list[Artifact] = []
        with self._write() as cur:
            # Checked under the write lock, which gc also holds to delete: an object present
            # here stays until this transaction has made it referenced. A reader must never
            # see a hollow artifact.
            for spec in specs:
                if not self.objects.exists(spec.digest):
                    raise IntegrityError(f"object {spec.digest} for {spec.dataset}/{spec.name} is not stored")
            by_key: dict[str, int] = {}
            for spec in specs:
                art_id, new = self._insert_artifact(cur, spec, by_key, run_id)
                if spec.key:
                    by_key[spec.key] = art_id
                art = self._get_by_id(art_id, cur)
                out.append(dataclasses.replace(art, new=new) if new else art)
            if task is not None:
                self._insert_task(cur, run_id, task)
                for output, index in (task_outputs or {}).items():
                    cur.execute(
                        "INSERT OR REPLACE INTO task_outputs (task_key, output, artifact_id) "
                        "VALUES (?, ?, ?)",
                        (task["task_key"], output, out[index].id),
                    )
        return out

    def _insert_artifact(self, cur: sqlite3.Cursor, spec: ArtifactSpec, by_key: dict, run_id) -> tuple[int, bool]:
        """Insert one artifact version; its id, and whether it is new (else an identical
        version was already recorded and is returned)."""
        dataset_id = self._dataset_id(spec.dataset, cur, create=True)
        parents: list[tuple[int, str]] = []
        for parent, role in spec.parents:
            if isinstance(parent, Artifact):
                pid = parent.id
            elif isinstance(parent, str):
                if parent not in by_key:
                    raise CatalogError(f"parent {parent!r} of {spec.name} is not in this batch")
                pid = by_key[parent]
            else:
                pid = int(parent)
            validate_name(role, "role")
            parents.append((pid, role))
        parents = sorted(set(parents))
        parameters = canonical_json(spec.parameters)
        identity = sha256_bytes(
            canonical_json(
                [spec.kind, spec.digest, spec.media_type, spec.member, parameters,
                 spec.producer, spec.code_version, parents]
            ).encode()
        )
        row = cur.execute(
            "SELECT id FROM artifacts WHERE dataset_id = ? AND name = ? AND identity = ?",
            (dataset_id, spec.name, identity),
        ).fetchone()
        if row is not None:
            # The same result again (a rerun, a cache hit): it becomes the current version.
            cur.execute("UPDATE artifacts SET latest = (id = ?) WHERE dataset_id = ? AND name = ?",
                        (row[0], dataset_id, spec.name))
            return row[0], False
        for pid, _ in parents:
            if cur.execute("SELECT 1 FROM artifacts WHERE id = ?", (pid,)).fetchone() is None:
                raise NotFoundError(f"parent artifact id {pid} of {spec.name} does not exist")
        version = cur.execute(
            "SELECT COALESCE(MAX(version), 0) + 1 FROM artifacts WHERE dataset_id = ? AND name = ?",
            (dataset_id, spec.name),
        ).fetchone()[0]
        cur.execute("UPDATE artifacts SET latest = 0 WHERE dataset_id = ? AND name = ? AND latest = 1",
                    (dataset_id, spec.name))
        cur.execute(
            "INSERT INTO artifacts (dataset_id, name, version, kind, media_type, size, digest, "
            "member, parameters, producer, code_version, run_id, created, metadata, identity, latest) "
            "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, 1)",
            (dataset_id, spec.name, version, spec.kind, spec.media_type, int(spec.size),
             spec.digest, spec.member, parameters, spec.producer, spec.code_version, run_id,
             utcnow(), canonical_json(spec.metadata), identity),
        )
        art_id = cur.lastrowid
        cur.executemany(
            "INSERT INTO lineage (child_id, parent_id, role) VALUES (?, ?, ?)",
            [(art_id, pid, role) for pid, role in parents],
        )
        return art_id, True

    # -- reading --------------------------------------------------------------------------

    def _get_by_id(self, art_id: int, cur: sqlite3.Cursor | None = None) -> Artifact:
        ex = cur or self._db
        row = ex.execute(
            f"SELECT {_ARTIFACT_COLUMNS} FROM artifacts a JOIN datasets d ON d.id = a.dataset_id "
            "WHERE a.id = ?",
            (art_id,),
        ).fetchone()
        if row is None:
            raise NotFoundError(f"no artifact with id {art_id}")
        return _artifact(row)

    def get(self, ref: str | Artifact | int) -> Artifact:
        """Resolve a reference (``dataset/name``, ``@version``, ``@tag``), an id, or an Artifact."""
        if isinstance(ref, Artifact):
            return ref
        if isinstance(ref, int):
            return self._get_by_id(ref)
        dataset, name, selector = parse_ref(ref)
        base = (
            f"SELECT {_ARTIFACT_COLUMNS} FROM artifacts a JOIN datasets d ON d.id = a.dataset_id "
            "WHERE d.name = ? AND a.name = ?"
        )
        if selector is None:
            rows = self._read(base + " ORDER BY a.latest DESC, a.version DESC LIMIT 1", (dataset, name))
        elif isinstance(selector, int):
            rows = self._read(base + " AND a.version = ?", (dataset, name, selector))
        else:
            rows = self._read(
                base + " AND a.version = (SELECT t.version FROM tags t JOIN datasets d2 "
                "ON d2.id = t.dataset_id WHERE d2.name = ? AND t.name = ? AND t.tag = ?)",
                (dataset, name, dataset, name, selector),
            )
        if not rows:
            raise NotFoundError(f"no artifact {ref!r} in catalog {self.root}")
        return _artifact(rows[0])

    def get_bytes(self, ref: str | Artifact | int) -> bytes:
        """The bytes of an artifact, checked against its digest on every read.

        Raises :class:`CorruptObjectError` (naming the artifact) when they no longer hash to
        it, :class:`NotFoundError` when the object is missing.
        """
        art = self.get(ref)
        try:
            return self.objects.get_bytes(art.digest)
        except CorruptObjectError as exc:
            raise CorruptObjectError(f"{art.ref} is corrupt: {exc} (run `pdbv catalog verify`)",
                                     digest=art.digest) from None
        except NotFoundError:
            raise NotFoundError(f"object {art.digest} of {art.ref} is missing from {self.objects_url}") from None

    def open(self, ref: str | Artifact | int) -> BinaryIO:
        """A binary file object over an artifact's verified bytes."""
        return io.BytesIO(self.get_bytes(ref))

    def read_table(self, ref: str | Artifact | int):
        """A Parquet artifact as a :class:`pyarrow.Table` (its bytes verified first)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        art = self.get(ref)
        if art.media_type != PARQUET:
            raise CatalogError(f"{art.ref} is {art.media_type}, not Parquet")
        # From a buffer, not a Python file object: pyarrow's reader threads can still hold one
        # when the interpreter exits, which aborts the process (seen with pyarrow 26).
        try:
            return pq.read_table(pa.BufferReader(self.get_bytes(art)))
        except pa.ArrowException as exc:
            raise IntegrityError(f"{art.ref} is not a readable Parquet file: {exc}") from None

    def location(self, ref: str | Artifact | int) -> str:
        """Where an artifact's bytes are (a local path or a URL)."""
        return self.objects.location(self.get(ref).digest)

    def ls(
        self,
        dataset: str | None = None,
        *,
        kind: str | None = None,
        name: str | None = None,
        member: str | None = None,
        all_versions: bool = False,
        where: Mapping[str, Any] | None = None,
        limit: int | None = None,
    ) -> list[Artifact]:
        """List artifacts (latest versions unless ``all_versions``), filtered.

        ``where`` maps metadata keys to required values (``{"label": "walk"}``); a key of the
        form ``param.NAME`` filters on a parameter instead.
        """
        clauses, params = [], []
        if dataset is not None:
            clauses.append("d.name = ?")
            params.append(validate_name(dataset, "dataset"))
        if kind is not None:
            clauses.append("a.kind = ?")
            params.append(kind)
        if name is not None:
            clauses.append("a.name = ?")
            params.append(name)
        if member is not None:
            clauses.append("a.member = ?")
            params.append(member)
        for key, value in (where or {}).items():
            column = "a.metadata"
            if key.startswith("param."):
                column, key = "a.parameters", key[len("param."):]
            validate_key(key, "filter key")
            clauses.append(f"json_extract({column}, ?) = ?")
            params.extend([f"$.{key}", value if not isinstance(value, bool) else int(value)])
        if not all_versions:
            clauses.append("a.latest = 1")
        sql = f"SELECT {_ARTIFACT_COLUMNS} FROM artifacts a JOIN datasets d ON d.id = a.dataset_id"
        if clauses:
            sql += " WHERE " + " AND ".join(clauses)
        sql += " ORDER BY d.name, a.name, a.version"
        if limit is not None:
            sql += " LIMIT ?"
            params.append(int(limit))
        return _artifacts(self._read(sql, params))

    def log(self, dataset: str, name: str) -> list[Artifact]:
        """Every version of ``dataset/name``, oldest first."""
        arts = self.ls(dataset, name=validate_name(name, "artifact"), all_versions=True)
        if not arts:
            raise NotFoundError(f"no artifact {dataset}/{name} in catalog {self.root}")
        return arts

    def lineage(self, ref: str | Artifact | int, *, direction: str = "up", depth: int | None = None) -> list[dict]:
        """Ancestors (``up``) or descendants (``down``) of an artifact, breadth first.

        Returns dicts with ``artifact``, ``role`` (of the edge), ``depth`` and ``via`` (the
        id of the artifact at the other end of the edge).
        """
        if direction not in ("up", "down"):
            raise ValueError("direction must be 'up' or 'down'")
        start = self.get(ref)
        near, far = ("child_id", "parent_id") if direction == "up" else ("parent_id", "child_id")
        seen = {start.id}
        frontier = [start.id]
        out: list[dict] = []
        level = 0
        while frontier and (depth is None or level < depth):
            level += 1
            marks = ",".join("?" * len(frontier))
            rows = self._read(
                f"SELECT {near}, {far}, role FROM lineage WHERE {near} IN ({marks}) ORDER BY {far}",
                frontier,
            )
            nxt = []
            for via, other, role in rows:
                out.append(dict(artifact=self._get_by_id(other), role=role, depth=level, via=via))
                if other not in seen:
                    seen.add(other)
                    nxt.append(other)
            frontier = nxt
        return out

    def parents(self, ref: str | Artifact | int) -> list[tuple[Artifact, str]]:
        """The direct parents of an artifact with their roles."""
        return [(e["artifact"], e["role"]) for e in self.lineage(ref, depth=1)]

    # -- tags -----------------------------------------------------------------------------

    def tag(self, ref: str | Artifact, tag: str) -> Artifact:
        """Point ``tag`` at an artifact version (moving it if it pointed elsewhere)."""
        validate_tag(tag)
        art = self.get(ref)
        with self._write() as cur:
            cur.execute(
                "INSERT INTO tags (dataset_id, name, tag, version, updated) VALUES "
                "(?, ?, ?, ?, ?) ON CONFLICT (dataset_id, name, tag) DO UPDATE SET "
                "version = excluded.version, updated = excluded.updated",
                (self._dataset_id(art.dataset, cur), art.name, tag, art.version, utcnow()),
            )
        return art

    def untag(self, dataset: str, name: str, tag: str) -> None:
        """Remove a tag; :class:`NotFoundError` if it does not exist."""
        validate_tag(tag)
        with self._write() as cur:
            cur.execute(
                "DELETE FROM tags WHERE dataset_id = ? AND name = ? AND tag = ?",
                (self._dataset_id(dataset, cur), validate_name(name, "artifact"), tag),
            )
            if cur.rowcount == 0:
                raise NotFoundError(f"no tag {tag!r} on {dataset}/{name}")

    def tags(self, dataset: str | None = None, name: str | None = None) -> list[dict]:
        """Tags, optionally of one dataset or one artifact."""
        sql = "SELECT d.name, t.name, t.tag, t.version, t.updated FROM tags t JOIN datasets d ON d.id = t.dataset_id"
        clauses, params = [], []
        if dataset is not None:
            clauses.append("d.name = ?")
            params.append(dataset)
        if name is not None:
            clauses.append("t.name = ?")
            params.append(name)
        if clauses:
            sql += " WHERE " + " AND ".join(clauses)
        rows = self._read(sql + " ORDER BY d.name, t.name, t.tag", params)
        return [dict(dataset=r[0], name=r[1], tag=r[2], version=r[3], updated=r[4]) for r in rows]

    # -- integrity ------------------------------------------------------------------------

    def referenced_digests(self) -> set[str]:
        return {r[0] for r in self._read("SELECT DISTINCT digest FROM artifacts")}

    def verify(self, progress=None) -> VerifyReport:
        """Rehash every referenced object; report missing and corrupt ones.

        ``progress``, if given, is called with ``(done, total)`` after each object.
        """
        report = VerifyReport()
        rows = self._read(
            "SELECT a.digest, d.name || '/' || a.name || '@' || a.version FROM artifacts a "
            "JOIN datasets d ON d.id = a.dataset_id ORDER BY a.digest"
        )
        by_digest: dict[str, list[str]] = {}
        for digest, ref in rows:
            by_digest.setdefault(digest, []).append(ref)
        total = len(by_digest)
        for i, (digest, refs) in enumerate(by_digest.items(), 1):
            report.checked += 1
            if not self.objects.exists(digest):
                report.missing.append(dict(digest=digest, artifacts=refs))
            elif self.objects.rehash(digest) != digest:
                report.corrupt.append(dict(digest=digest, artifacts=refs))
            if progress:
                progress(i, total)
        report.stale_temporaries = self.objects.stale_temporaries(older_than_s=0)
        return report

    def gc(self, *, dry_run: bool = True, grace_s: float = GC_GRACE_S,
           temporaries_older_than_s: float = 3600.0) -> GcReport:
        """Remove objects no artifact references, and stale temporaries. Dry run by default.

        Safe beside running writers: an object is a candidate only when no artifact
        references it *and* no writer has written or re-used it for ``grace_s`` seconds (a
        commit in flight has stored its objects but not registered them yet). Each deletion
        re-checks both under the catalog's write lock, which a commit holds while it checks
        that its objects exist. Every removal is logged in the ``gc_log`` table.
        """
        referenced = self.referenced_digests()
        report = GcReport(dry_run=dry_run)
        sizes = {}
        for digest in self.objects.iter_digests():
            if digest in referenced:
                continue
            try:
                if self.objects.age(digest) < grace_s:
                    continue
                sizes[digest] = self.objects.size(digest)
            except NotFoundError:
                continue
            report.unreferenced.append(digest)
        report.temporaries = self.objects.stale_temporaries(temporaries_older_than_s)
        report.bytes = sum(sizes.values())
        if dry_run:
            return report
        deleted = []
        for digest in report.unreferenced:
            with self._write() as cur:
                # Re-check under the write lock: a concurrent writer may have registered it.
                if cur.execute("SELECT 1 FROM artifacts WHERE digest = ? LIMIT 1", (digest,)).fetchone():
                    continue
                if not self.objects.delete_if_stale(digest, grace_s):
                    continue
                deleted.append(digest)
                cur.execute(
                    "INSERT INTO gc_log (at, digest, size, action) VALUES (?, ?, ?, 'deleted')",
                    (utcnow(), digest, sizes[digest]),
                )
        report.unreferenced = deleted
        report.bytes = sum(sizes[d] for d in deleted)
        for name in report.temporaries:
            self.objects.remove_temporary(name)
        return report

    def discard_unreferenced(self, digests: Iterable[str]) -> None:
        """Delete just-written objects that no artifact references (a failed step's output)."""
        for digest in set(digests):
            with self._write() as cur:
                if cur.execute("SELECT 1 FROM artifacts WHERE digest = ? LIMIT 1", (digest,)).fetchone():
                    continue
                self.objects.delete(digest)

    # -- runs and tasks -------------------------------------------------------------------

    def start_run(self, workflow: str, dataset: str, parameters: Mapping | None = None, scheduler: str = "") -> int:
        """Record a new run as ``running``; return its id."""
        now = utcnow()
        with self._write() as cur:
            self._dataset_id(dataset, cur, create=True)
            cur.execute(
                "INSERT INTO runs (workflow, dataset, parameters, scheduler, status, started, host, "
                "pid, heartbeat) VALUES (?, ?, ?, ?, 'running', ?, ?, ?, ?)",
                (workflow, dataset, canonical_json(dict(parameters or {})), scheduler, now,
                 socket.gethostname(), os.getpid(), now),
            )
            return cur.lastrowid

    def heartbeat(self, run_id: int) -> None:
        """Record that a running run's driver is alive (call every :data:`HEARTBEAT_S`)."""
        with self._write() as cur:
            cur.execute("UPDATE runs SET heartbeat = ? WHERE id = ? AND status = 'running'",
                        (utcnow(), int(run_id)))

    def finish_run(self, run_id: int, status: str, error: str | None = None) -> None:
        with self._write() as cur:
            cur.execute(
                "UPDATE runs SET status = ?, ended = ?, error = ? WHERE id = ?",
                (status, utcnow(), error, run_id),
            )

    def record_task(self, run_id: int, task: Mapping, current: Sequence[int] = ()) -> None:
        """Record a task that produced no artifacts (a cache hit or a failure); the artifact
        ids in ``current`` (a cache hit's outputs) become their names' current versions, in
        the same transaction: a rerun that finds an older result in the cache makes it the
        one ``dataset/name`` and the SQL views mean again."""
        with self._write() as cur:
            self._insert_task(cur, run_id, task)
            for art_id in current:
                cur.execute("UPDATE artifacts SET latest = (id = ?) WHERE (dataset_id, name) = "
                            "(SELECT dataset_id, name FROM artifacts WHERE id = ?)", (int(art_id), int(art_id)))

    @staticmethod
    def _insert_task(cur: sqlite3.Cursor, run_id, task: Mapping) -> None:
        params = task.get("parameters")
        cur.execute(
            "INSERT INTO tasks (run_id, stage, member, task_key, status, cache_hit, started, "
            "ended, seconds, error, parameters, worker) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (run_id, task["stage"], task.get("member"), task["task_key"], task["status"],
             int(bool(task.get("cache_hit"))), task.get("started"), task.get("ended"),
             task.get("seconds"), task.get("error"), None if params is None else canonical_json(params),
             task.get("worker")),
        )

    def task_outputs(self, task_key: str) -> dict[str, Artifact] | None:
        """The artifacts a finished task with this key produced, or None if it never ran."""
        rows = self._read(
            "SELECT output, artifact_id FROM task_outputs WHERE task_key = ?", (task_key,)
        )
        if not rows:
            return None
        return {output: self._get_by_id(aid) for output, aid in rows}

    def runs(self, limit: int = 50, workflow: str | None = None, dataset: str | None = None) -> list[dict]:
        """Recent runs, newest first, with task counts."""
        clauses, params = [], []
        if workflow:
            clauses.append("r.workflow = ?")
            params.append(workflow)
        if dataset:
            clauses.append("r.dataset = ?")
            params.append(dataset)
        where = (" WHERE " + " AND ".join(clauses)) if clauses else ""
        rows = self._read(
            "SELECT r.id, r.workflow, r.dataset, r.parameters, r.scheduler, r.status, r.started, "
            "r.ended, r.error, COUNT(t.id), COALESCE(SUM(t.cache_hit), 0), "
            "COALESCE(SUM(t.status = 'failed'), 0), r.host, r.pid, r.heartbeat FROM runs r "
            f"LEFT JOIN tasks t ON t.run_id = r.id{where} GROUP BY r.id ORDER BY r.id DESC LIMIT ?",
            [*params, int(limit)],
        )
        return [
            dict(id=r[0], workflow=r[1], dataset=r[2], parameters=json.loads(r[3]), scheduler=r[4],
                 status=_run_status(r[5], r[12], r[13], r[14]), started=r[6], ended=r[7], error=r[8],
                 tasks=r[9], cached=r[10], failed=r[11], host=r[12], pid=r[13], heartbeat=r[14])
            for r in rows
        ]

    def run(self, run_id: int) -> dict:
        """One run with its task records."""
        runs = [r for r in self.runs(limit=1_000_000) if r["id"] == int(run_id)]
        if not runs:
            raise NotFoundError(f"no run {run_id}")
        rows = self._read(
            "SELECT stage, member, task_key, status, cache_hit, started, ended, seconds, error, parameters, "
            "worker FROM tasks WHERE run_id = ? ORDER BY id",
            (int(run_id),),
        )
        runs[0]["task_records"] = [
            dict(stage=r[0], member=r[1], task_key=r[2], status=r[3], cache_hit=bool(r[4]),
                 started=r[5], ended=r[6], seconds=r[7], error=r[8],
                 parameters=None if r[9] is None else json.loads(r[9]), worker=r[10])
            for r in rows
        ]
        return runs[0]

    # -- SQL over contents ----------------------------------------------------------------

    def sql(self, query: str, params: Sequence | None = None, *, all_versions: bool = False):
        """Run DuckDB SQL over the catalog; return a :class:`pyarrow.Table`.

        Views: ``artifacts`` (metadata of every artifact version, with ``latest``), and one
        view per tabular table name (an artifact's ``metadata['table']``, else its kind, with
        ``-`` as ``_``) over the latest versions' Parquet files (every version with
        ``all_versions``), with ``_dataset``, ``_name``, ``_version`` and ``_member`` columns.
        """
        from .query import run_sql

        return run_sql(self, query, params, all_versions=all_versions)


def _read_only_mount(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    try:  # a killed process its parent has not reaped yet is a zombie: gone all the same
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[-1].split()[0] != b"Z"
    except (OSError, IndexError):
        return True


def _run_status(status: str, host: str | None, pid: int | None, heartbeat: str | None) -> str:
    """A recorded 'running' is 'abandoned' when its driver is gone: its process no longer
    exists on this host, or its heartbeat (any host) is older than HEARTBEAT_STALE_S."""
    if status != "running" or heartbeat is None:
        return status
    if host == socket.gethostname() and pid is not None and not _process_alive(pid):
        return "abandoned"
    age = (datetime.now(timezone.utc) - datetime.fromisoformat(heartbeat)).total_seconds()
    return "abandoned" if age > HEARTBEAT_STALE_S else status


def _migrate(cur: sqlite3.Cursor) -> None:
    """Bring catalogs made by earlier pdbv versions up to the current schema."""
    task_columns = {r[1] for r in cur.execute("PRAGMA table_info(tasks)").fetchall()}
    if task_columns and "parameters" not in task_columns:
        cur.execute("ALTER TABLE tasks ADD COLUMN parameters TEXT")
    if task_columns and "worker" not in task_columns:
        cur.execute("ALTER TABLE tasks ADD COLUMN worker TEXT")
    run_columns = {r[1] for r in cur.execute("PRAGMA table_info(runs)").fetchall()}
    for column, sql_type in (("host", "TEXT"), ("pid", "INTEGER"), ("heartbeat", "TEXT")):
        if run_columns and column not in run_columns:
            cur.execute(f"ALTER TABLE runs ADD COLUMN {column} {sql_type}")
    columns = {r[1] for r in cur.execute("PRAGMA table_info(artifacts)").fetchall()}
    if columns and "latest" not in columns:
        cur.execute("ALTER TABLE artifacts ADD COLUMN latest INTEGER NOT NULL DEFAULT 0")
        cur.execute("UPDATE artifacts SET latest = (version = (SELECT MAX(b.version) FROM artifacts b "
                    "WHERE b.dataset_id = artifacts.dataset_id AND b.name = artifacts.name))")


def table_to_parquet_bytes(table) -> bytes:
    """Parquet bytes of a pyarrow Table (zstd); the same table gives the same bytes."""
    import pyarrow.parquet as pq

    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd")
    return sink.getvalue()


def open_catalog(location: str | os.PathLike | None = None, *, objects: str | None = None, create: bool = False) -> Catalog:
    """Open a catalog; ``location`` defaults to ``$PDBV_CATALOG`` or ``./.pdbv``.

    A location holding no catalog raises :class:`NotFoundError` (a mistyped path must not
    open as an empty catalog) unless ``create=True``, which makes one there. This is the
    entry point for programs and notebooks; stage code never calls it.
    """
    location = location or os.environ.get("PDBV_CATALOG") or ".pdbv"
    return Catalog(location, objects=objects, create=create)
