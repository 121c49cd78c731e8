"""Content-addressed, immutable object storage.

Objects live at ``<root>/<sha256[:2]>/<sha256>``. A write goes to a temporary name under
``<root>/tmp/`` and is renamed into place, so a reader never sees a partial object and a
writer killed half-way leaves only a temporary file (removed by :meth:`ObjectStore.gc`).

:class:`LocalObjectStore` uses the operating system directly (atomic ``os.replace``).
:class:`FsspecObjectStore` takes any fsspec URL (``s3://bucket/prefix``, ``memory://x``...)
for a store shared by the machines of a dask cluster.
"""

from __future__ import annotations

import hashlib
import io
import os
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from .errors import CatalogError, CorruptObjectError, IntegrityError, NotFoundError, StorageError

CHUNK = 1 << 20
_HEX = set("0123456789abcdef")
# An unreferenced object younger than this is a commit in flight (written or re-used by a
# writer that has not registered it yet), so gc leaves it alone.
GC_GRACE_S = 3600.0
# Filesystems that live inside one process: dask worker processes cannot see them.
PROCESS_LOCAL_PROTOCOLS = ("memory",)


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a local file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(CHUNK), b""):
            h.update(chunk)
    return h.hexdigest()


def _verified(data: bytes, digest: str, where: str) -> bytes:
    actual = sha256_bytes(data)
    if actual != digest:
        raise CorruptObjectError(f"object {digest} in {where} is corrupt: its bytes hash to {actual}",
                                 digest=digest)
    return data


def check_digest(digest: str) -> str:
    """Refuse anything that is not a 64-character lower-case hex digest (no path tricks)."""
    if not isinstance(digest, str) or len(digest) != 64 or not set(digest) <= _HEX:
        raise IntegrityError(f"not a sha256 digest: {digest!r}")
    return digest


class ObjectStore:
    """Interface of an object store; see the module docstring for the layout."""

    url: str

    def put_bytes(self, data: bytes) -> tuple[str, int]:
        """Store ``data``; return ``(digest, size)``. Storing existing content is a no-op."""
        raise NotImplementedError

    def put_file(self, path: str | os.PathLike) -> tuple[str, int]:
        """Store a local file's bytes, streaming; return ``(digest, size)``."""
        raise NotImplementedError

    def get_bytes(self, digest: str, *, verify: bool = True) -> bytes:
        """The bytes of object ``digest``, checked against the digest unless ``verify`` is
        false: :class:`NotFoundError` if absent, :class:`CorruptObjectError` if they differ."""
        data = self._read(digest)
        return _verified(data, digest, self.url) if verify else data

    def open(self, digest: str) -> BinaryIO:
        """A binary file object over object ``digest``'s bytes, verified before it is returned
        (:class:`CorruptObjectError` if they do not hash to the digest)."""
        return io.BytesIO(self.get_bytes(digest))

    def _read(self, digest: str) -> bytes:
        raise NotImplementedError

    def size(self, digest: str) -> int:
        """The object's size in bytes."""
        raise NotImplementedError

    def age(self, digest: str) -> float:
        """Seconds since the object was last written or re-used by a writer."""
        raise NotImplementedError

    def delete_if_stale(self, digest: str, older_than_s: float) -> bool:
        """Delete the object unless a writer wrote or re-used it in the last ``older_than_s``
        seconds; whether it was deleted."""
        raise NotImplementedError

    def exists(self, digest: str) -> bool:
        raise NotImplementedError

    def delete(self, digest: str) -> None:
        raise NotImplementedError

    def location(self, digest: str) -> str:
        """Where the object is: a local path, or a URL for remote stores."""
        raise NotImplementedError

    def iter_digests(self) -> Iterator[str]:
        """Every stored object's digest."""
        raise NotImplementedError

    def stale_temporaries(self, older_than_s: float = 3600.0) -> list[str]:
        """Temporary files left by killed writers, older than ``older_than_s`` seconds."""
        raise NotImplementedError

    def remove_temporary(self, name: str) -> None:
        raise NotImplementedError

    def rehash(self, digest: str) -> str:
        """Recompute the sha256 of a stored object."""
        return sha256_bytes(self.get_bytes(digest, verify=False))


class LocalObjectStore(ObjectStore):
    """Objects in a local directory, written with fsync and atomic rename."""

    def __init__(self, root: str | os.PathLike, *, fsync: bool = True):
        self.root = Path(root).resolve()
        self.url = str(self.root)
        self.fsync = fsync
        try:
            (self.root / "tmp").mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StorageError(f"cannot use object store {self.url}: {_os_reason(exc)}") from None

    def _path(self, digest: str) -> Path:
        check_digest(digest)
        return self.root / digest[:2] / digest

    def _reuse(self, digest: str) -> bool:
        """Mark an existing object as just used (gc's grace period starts again); whether it
        exists. A gc that removes it first makes this false, and the writer writes it anew."""
        try:
            os.utime(self._path(digest))
            return True
        except FileNotFoundError:
            return False
        except OSError:  # a read-only store: the object is there, and no gc can run on it
            return self._path(digest).exists()

    def _install(self, tmp: Path, digest: str) -> None:
        final = self._path(digest)
        if self._reuse(digest):
            tmp.unlink(missing_ok=True)
            return
        final.parent.mkdir(exist_ok=True)
        os.replace(tmp, final)

    def _tmp(self) -> Path:
        return self.root / "tmp" / f"{uuid.uuid4().hex}.part"

    def _write(self, fill) -> tuple[str, int]:
        """Write through ``fill(file) -> (digest, size)`` into a temporary file and install it;
        on any failure the temporary file is removed and a :class:`StorageError` says why."""
        tmp = self._tmp()
        try:
            with open(tmp, "wb") as f:
                digest, size = fill(f)
                if self.fsync:
                    f.flush()
                    os.fsync(f.fileno())
            self._install(tmp, digest)
            return digest, size
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise StorageError(f"cannot write an object to {self.url}: {_os_reason(exc)}") from None
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def put_bytes(self, data: bytes) -> tuple[str, int]:
        digest = sha256_bytes(data)
        if self._reuse(digest):
            return digest, len(data)

        def fill(f):
            f.write(data)
            return digest, len(data)

        return self._write(fill)

    def put_file(self, path: str | os.PathLike) -> tuple[str, int]:
        try:
            src = open(path, "rb")  # noqa: SIM115 - closed below, after the write
        except OSError as exc:
            raise StorageError(f"cannot read {path}: {_os_reason(exc)}") from None

        def fill(dst):
            h, size = hashlib.sha256(), 0
            for chunk in iter(lambda: src.read(CHUNK), b""):
                h.update(chunk)
                dst.write(chunk)
                size += len(chunk)
            return h.hexdigest(), size

        with src:
            return self._write(fill)

    def _read(self, digest: str) -> bytes:
        try:
            return self._path(digest).read_bytes()
        except FileNotFoundError:
            raise NotFoundError(f"object {digest} is missing from {self.url}") from None
        except OSError as exc:
            raise StorageError(f"cannot read object {digest} from {self.url}: {_os_reason(exc)}") from None

    def exists(self, digest: str) -> bool:
        return self._path(digest).exists()

    def delete(self, digest: str) -> None:
        self._path(digest).unlink(missing_ok=True)

    def size(self, digest: str) -> int:
        try:
            return self._path(digest).stat().st_size
        except FileNotFoundError:
            raise NotFoundError(f"object {digest} is missing from {self.url}") from None

    def age(self, digest: str) -> float:
        try:
            return time.time() - self._path(digest).stat().st_mtime
        except FileNotFoundError:
            raise NotFoundError(f"object {digest} is missing from {self.url}") from None

    def delete_if_stale(self, digest: str, older_than_s: float) -> bool:
        # Renamed aside first, then judged: a writer that re-uses the object (utime) either
        # touched it before the rename (we see the new time and put it back) or finds it gone
        # and writes it anew. No window in which a re-used object disappears.
        final = self._path(digest)
        aside = self.root / "tmp" / f"{digest}.{uuid.uuid4().hex}.gc"
        try:
            os.rename(final, aside)
        except FileNotFoundError:
            return False
        if time.time() - aside.stat().st_mtime < older_than_s:
            if final.exists():  # a writer wrote it anew meanwhile
                aside.unlink()
            else:
                os.replace(aside, final)
            return False
        aside.unlink()
        return True

    def location(self, digest: str) -> str:
        return str(self._path(digest))

    def iter_digests(self) -> Iterator[str]:
        for sub in sorted(self.root.iterdir()):
            if len(sub.name) == 2 and sub.is_dir():
                for p in sorted(sub.iterdir()):
                    if len(p.name) == 64 and set(p.name) <= _HEX:
                        yield p.name

    def stale_temporaries(self, older_than_s: float = 3600.0) -> list[str]:
        now = time.time()
        out = []
        for p in (self.root / "tmp").iterdir():
            try:
                if now - p.stat().st_mtime >= older_than_s:
                    out.append(p.name)
            except FileNotFoundError:
                continue
        return sorted(out)

    def remove_temporary(self, name: str) -> None:
        if "/" in name or name.startswith("."):
            raise IntegrityError(f"not a temporary file name: {name!r}")
        (self.root / "tmp" / name).unlink(missing_ok=True)


class FsspecObjectStore(ObjectStore):
    """Objects under any fsspec URL. Writes go to ``tmp/`` then are moved into place."""

    def __init__(self, url: str, **storage_options):
        import fsspec

        self.fs, path = fsspec.core.url_to_fs(url, **storage_options)
        protocols = (self.fs.protocol,) if isinstance(self.fs.protocol, str) else tuple(self.fs.protocol)
        local = sorted(set(protocols) & set(PROCESS_LOCAL_PROTOCOLS))
        if local:
            raise CatalogError(
                f"object store {url!r} lives in this process's memory ({local[0]}://): dask worker "
                "processes cannot see it, so every task would fail; use a local folder or a store "
                "every worker reaches (s3://..., gcs://..., a shared file system)")
        self.root = path.rstrip("/")
        self.url = url
        try:
            self.fs.makedirs(f"{self.root}/tmp", exist_ok=True)
        except Exception as exc:  # each backend has its own errors (botocore's NoCredentialsError...)
            raise StorageError(f"cannot open object store {url}: {type(exc).__name__}: {exc}") from None

    def _path(self, digest: str) -> str:
        check_digest(digest)
        return f"{self.root}/{digest[:2]}/{digest}"

    # An object that exists is written again rather than skipped: that renews its time, which
    # is what keeps gc's grace period from removing an object a writer is about to register
    # (fsspec has no portable "touch" for object stores).
    def _install(self, tmp: str, digest: str) -> None:
        self.fs.makedirs(f"{self.root}/{digest[:2]}", exist_ok=True)
        self.fs.mv(tmp, self._path(digest))

    def put_bytes(self, data: bytes) -> tuple[str, int]:
        digest = sha256_bytes(data)
        tmp = f"{self.root}/tmp/{uuid.uuid4().hex}.part"
        try:
            self.fs.pipe_file(tmp, data)
            self._install(tmp, digest)
        except OSError as exc:
            self._discard(tmp)
            raise StorageError(f"cannot write an object to {self.url}: {_os_reason(exc)}") from None
        return digest, len(data)

    def put_file(self, path: str | os.PathLike) -> tuple[str, int]:
        tmp = f"{self.root}/tmp/{uuid.uuid4().hex}.part"
        h, size = hashlib.sha256(), 0
        try:
            with open(path, "rb") as src, self.fs.open(tmp, "wb") as dst:
                for chunk in iter(lambda: src.read(CHUNK), b""):
                    h.update(chunk)
                    dst.write(chunk)
                    size += len(chunk)
            self._install(tmp, h.hexdigest())
        except OSError as exc:
            self._discard(tmp)
            raise StorageError(f"cannot store {path} in {self.url}: {_os_reason(exc)}") from None
        return h.hexdigest(), size

    def _discard(self, tmp: str) -> None:
        try:
            if self.fs.exists(tmp):
                self.fs.rm_file(tmp)
        except OSError:
            pass  # the store refuses even that; gc's temporaries sweep will find it

    def _read(self, digest: str) -> bytes:
        try:
            return self.fs.cat_file(self._path(digest))
        except FileNotFoundError:
            raise NotFoundError(f"object {digest} is missing from {self.url}") from None
        except OSError as exc:
            raise StorageError(f"cannot read object {digest} from {self.url}: {_os_reason(exc)}") from None

    def size(self, digest: str) -> int:
        try:
            return int(self.fs.size(self._path(digest)))
        except FileNotFoundError:
            raise NotFoundError(f"object {digest} is missing from {self.url}") from None

    def age(self, digest: str) -> float:
        try:
            modified = self.fs.modified(self._path(digest))
        except FileNotFoundError:
            raise NotFoundError(f"object {digest} is missing from {self.url}") from None
        except NotImplementedError:
            return 0.0  # no times: never old enough to collect
        return time.time() - modified.timestamp()

    def delete_if_stale(self, digest: str, older_than_s: float) -> bool:
        # Best effort on stores without an atomic rename: the age is read just before the
        # delete, under the catalog's write lock, so only a writer re-using the object in that
        # instant can lose it (and its commit then fails with IntegrityError, never silently).
        if not self.exists(digest) or self.age(digest) < older_than_s:
            return False
        self.fs.rm_file(self._path(digest))
        return True

    def exists(self, digest: str) -> bool:
        return self.fs.exists(self._path(digest))

    def delete(self, digest: str) -> None:
        if self.exists(digest):
            self.fs.rm_file(self._path(digest))

    def location(self, digest: str) -> str:
        return self.fs.unstrip_protocol(self._path(digest))

    def iter_digests(self) -> Iterator[str]:
        for entry in sorted(self.fs.find(self.root)):
            name = entry.rsplit("/", 1)[-1]
            if len(name) == 64 and set(name) <= _HEX and entry.rsplit("/", 2)[-2] != "tmp":
                yield name

    def stale_temporaries(self, older_than_s: float = 3600.0) -> list[str]:
        out = []
        try:
            entries = self.fs.ls(f"{self.root}/tmp", detail=True)
        except FileNotFoundError:
            # An object store has no folders: the prefix is gone once its last write is moved.
            return []
        for entry in entries:
            created = entry.get("created") or entry.get("mtime")
            age = time.time() - created.timestamp() if hasattr(created, "timestamp") else older_than_s
            if age >= older_than_s:
                out.append(entry["name"].rsplit("/", 1)[-1])
        return sorted(out)

    def remove_temporary(self, name: str) -> None:
        if "/" in name or name.startswith("."):
            raise IntegrityError(f"not a temporary file name: {name!r}")
        path = f"{self.root}/tmp/{name}"
        if self.fs.exists(path):
            self.fs.rm_file(path)


def _os_reason(exc: OSError) -> str:
    """An OS error as people read it: ``No space left on device (errno 28)``."""
    reason = exc.strerror or str(exc)
    return f"{reason} (errno {exc.errno})" if exc.errno else reason


def open_object_store(url: str | os.PathLike, **storage_options) -> ObjectStore:
    """Open the store at a local path (or ``file://`` URL) or any other fsspec URL."""
    text = os.fspath(url)
    if "://" not in text:
        return LocalObjectStore(text)
    if text.startswith("file://"):
        return LocalObjectStore(text[len("file://"):])
    return FsspecObjectStore(text, **storage_options)
