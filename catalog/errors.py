"""Typed errors raised by the catalog."""

from __future__ import annotations


class CatalogError(Exception):
    """Base class of every error the catalog raises."""


class InvalidNameError(CatalogError, ValueError):
    """A dataset, artifact, tag or key name that the catalog refuses (for example ``../x``)."""


class InvalidReferenceError(CatalogError, ValueError):
    """A reference that is not of the form ``dataset/name[@version|@tag]``."""


class NotFoundError(CatalogError, KeyError):
    """A dataset, artifact, version, tag, run or object that does not exist."""

    def __str__(self) -> str:  # KeyError quotes its message; we want it plain
        return str(self.args[0]) if self.args else ""


class IntegrityError(CatalogError):
    """An object whose bytes do not hash to its digest, or an inconsistent catalog."""


class QueryError(CatalogError):
    """A SQL query over artifact contents that DuckDB refused."""


class CorruptObjectError(IntegrityError):
    """An object whose bytes no longer hash to its digest (bit rot, a stray write).

    ``digest`` is the object's; the message names the artifact where the catalog knows it.
    """

    def __init__(self, message: str, *, digest: str | None = None):
        super().__init__(message)
        self.digest = digest


class StorageError(CatalogError):
    """The object store could not be read or written (disk full, read-only, permissions)."""


class QueryRefusedError(QueryError):
    """A SQL statement that is not a read-only query (``catalog query`` never writes)."""
