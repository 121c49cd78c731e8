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
import os
import shutil
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from .errors import IntegrityError, NotFoundError

CHUNK = 1 << 20
_HEX = set("0123456789abcdef")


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

    def get_bytes(self, digest: str) -> bytes:
        """The bytes of object ``digest``; :class:`NotFoundError` if absent."""
        raise NotImplementedError

    def open(self, digest: str) -> BinaryIO:
        """A binary file object reading object ``digest``."""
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
        h = hashlib.sha256()
        with self.open(digest) as f:
            for chunk in iter(lambda: f.read(CHUNK), b""):
                h.update(chunk)
        return h.hexdigest()


class LocalObjectStore(ObjectStore):
    """Objects in a local directory, written with fsync and atomic rename."""

    def __init__(self, root: str | os.PathLike, *, fsync: bool = True):
        self.root = Path(root).resolve()
        self.url = str(self.root)
        self.fsync = fsync
        (self.root / "tmp").mkdir(parents=True, exist_ok=True)

    def _path(self, digest: str) -> Path:
        check_digest(digest)
        return self.root / digest[:2] / digest

    def _install(self, tmp: Path, digest: str) -> None:
        final = self._path(digest)
        if final.exists():
            tmp.unlink(missing_ok=True)
            return
        final.parent.mkdir(exist_ok=True)
        os.replace(tmp, final)

    def _tmp(self) -> Path:
        return self.root / "tmp" / f"{uuid.uuid4().hex}.part"

    def put_bytes(self, data: bytes) -> tuple[str, int]:
        digest = sha256_bytes(data)
        if self._path(digest).exists():
            return digest, len(data)
        tmp = self._tmp()
        with open(tmp, "wb") as f:
            f.write(data)
            if self.fsync:
                f.flush()
                os.fsync(f.fileno())
        self._install(tmp, digest)
        return digest, len(data)

    def put_file(self, path: str | os.PathLike) -> tuple[str, int]:
        h = hashlib.sha256()
        size = 0
        tmp = self._tmp()
        with open(path, "rb") as src, open(tmp, "wb") as dst:
            for chunk in iter(lambda: src.read(CHUNK), b""):
                h.update(chunk)
                dst.write(chunk)
                size += len(chunk)
            if self.fsync:
                dst.flush()
                os.fsync(dst.fileno())
        self._install(tmp, h.hexdigest())
        return h.hexdigest(), size

    def get_bytes(self, digest: str) -> bytes:
        try:
            return self._path(digest).read_bytes()
        except FileNotFoundError:
            raise NotFoundError(f"object {digest} is missing from {self.url}") from None

    def open(self, digest: str) -> BinaryIO:
        try:
            return open(self._path(digest), "rb")
        except FileNotFoundError:
            raise NotFoundError(f"object {digest} is missing from {self.url}") from None

    def exists(self, digest: str) -> bool:
        return self._path(digest).exists()

    def delete(self, digest: str) -> None:
        self._path(digest).unlink(missing_ok=True)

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
        self.root = path.rstrip("/")
        self.url = url
        self.fs.makedirs(f"{self.root}/tmp", exist_ok=True)

    def _path(self, digest: str) -> str:
        check_digest(digest)
        return f"{self.root}/{digest[:2]}/{digest}"

    def put_bytes(self, data: bytes) -> tuple[str, int]:
        digest = sha256_bytes(data)
        final = self._path(digest)
        if not self.fs.exists(final):
            tmp = f"{self.root}/tmp/{uuid.uuid4().hex}.part"
            self.fs.pipe_file(tmp, data)
            self.fs.makedirs(f"{self.root}/{digest[:2]}", exist_ok=True)
            self.fs.mv(tmp, final)
        return digest, len(data)

    def put_file(self, path: str | os.PathLike) -> tuple[str, int]:
        digest = sha256_file(path)
        final = self._path(digest)
        if not self.fs.exists(final):
            tmp = f"{self.root}/tmp/{uuid.uuid4().hex}.part"
            with open(path, "rb") as src, self.fs.open(tmp, "wb") as dst:
                shutil.copyfileobj(src, dst, CHUNK)
            self.fs.makedirs(f"{self.root}/{digest[:2]}", exist_ok=True)
            self.fs.mv(tmp, final)
        return digest, os.path.getsize(path)

    def get_bytes(self, digest: str) -> bytes:
        try:
            return self.fs.cat_file(self._path(digest))
        except FileNotFoundError:
            raise NotFoundError(f"object {digest} is missing from {self.url}") from None

    def open(self, digest: str) -> BinaryIO:
        if not self.exists(digest):
            raise NotFoundError(f"object {digest} is missing from {self.url}")
        return self.fs.open(self._path(digest), "rb")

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
        for entry in self.fs.ls(f"{self.root}/tmp", detail=True):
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


def open_object_store(url: str | os.PathLike, **storage_options) -> ObjectStore:
    """Open the store at a local path (or ``file://`` URL) or any other fsspec URL."""
    text = os.fspath(url)
    if "://" not in text:
        return LocalObjectStore(text)
    if text.startswith("file://"):
        return LocalObjectStore(text[len("file://"):])
    return FsspecObjectStore(text, **storage_options)
