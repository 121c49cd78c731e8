"""Versioned artifact catalog: content-addressed objects, SQLite metadata, lineage, runs, tags.

The catalog knows nothing of motion: it stores bytes (and Parquet tables) with a kind, a
version per ``(dataset, name)``, parameters, producer and lineage, and answers queries
about them (Python, CLI, and SQL through DuckDB). It imports nothing else of pdbv.

Layout on disk (the default local catalog)::

    .pdbv/
      catalog.sqlite        metadata (WAL mode)
      objects/ab/ab12...    immutable objects named by their sha256
      objects/tmp/          in-flight writes (atomic rename into place)
"""

from .core import (
    OCTET,
    PARQUET,
    Artifact,
    ArtifactSpec,
    Catalog,
    GcReport,
    VerifyReport,
    canonical_json,
    open_catalog,
    parse_ref,
    table_to_parquet_bytes,
)
from .errors import (
    CatalogError,
    CorruptObjectError,
    IntegrityError,
    InvalidNameError,
    InvalidReferenceError,
    NotFoundError,
    QueryError,
    QueryRefusedError,
    StorageError,
)
from .names import sanitize_name, validate_key, validate_name, validate_tag
from .objects import ObjectStore, open_object_store, sha256_bytes, sha256_file

__all__ = [
    "OCTET", "PARQUET", "Artifact", "ArtifactSpec", "Catalog", "CatalogError", "CorruptObjectError", "GcReport",
    "IntegrityError", "InvalidNameError", "InvalidReferenceError", "NotFoundError",
    "ObjectStore", "QueryError", "QueryRefusedError", "StorageError", "VerifyReport", "canonical_json", "open_catalog",
    "open_object_store", "parse_ref", "sanitize_name", "sha256_bytes", "sha256_file",
    "table_to_parquet_bytes", "validate_key", "validate_name", "validate_tag",
]
