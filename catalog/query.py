"""SQL over catalog metadata and tabular artifact contents, with DuckDB.

DuckDB reads metadata from an Arrow snapshot of the SQLite tables (its sqlite extension
cannot be downloaded here) and contents with ``read_parquet`` over object paths. User SQL
runs with external access switched off and the configuration locked, so a query can read
the catalog's objects and nothing else on the machine.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import TYPE_CHECKING

from .errors import CorruptObjectError, NotFoundError, QueryError, QueryRefusedError
from .media import PARQUET

if TYPE_CHECKING:
    from .core import Catalog

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def view_name(table: str) -> str:
    """The SQL view name of a table or kind (``skeleton-curves`` -> ``skeleton_curves``)."""
    return table.replace("-", "_").replace(".", "_")


def _artifact_snapshot(cat: Catalog):
    import pyarrow as pa

    rows = cat._read(
        "SELECT a.id, d.name, a.name, a.version, a.kind, a.media_type, a.size, a.digest, "
        "a.member, a.parameters, a.metadata, a.producer, a.code_version, a.run_id, a.created, "
        "a.latest FROM artifacts a JOIN datasets d ON d.id = a.dataset_id"
    )
    names = ["id", "dataset", "name", "version", "kind", "media_type", "size", "digest",
             "member", "parameters", "metadata", "producer", "code_version", "run_id",
             "created", "latest"]
    types = [pa.int64(), pa.string(), pa.string(), pa.int64(), pa.string(), pa.string(),
             pa.int64(), pa.string(), pa.string(), pa.string(), pa.string(), pa.string(),
             pa.string(), pa.int64(), pa.string(), pa.bool_()]
    columns = list(zip(*rows, strict=True)) if rows else [[] for _ in names]
    return pa.table(
        {n: pa.array([bool(v) for v in c] if t == pa.bool_() else list(c), type=t)
         for n, c, t in zip(names, columns, types, strict=True)}
    )


def check_read_only(query: str, con=None) -> None:
    """Refuse, before anything runs, SQL that is not exactly one read-only query (``SELECT``,
    ``WITH ... SELECT``, ``FROM ...``, ``DESCRIBE``, ``SUMMARIZE``, ``EXPLAIN``): no ``COPY``,
    ``CREATE``, ``INSERT``, ``SET``, ``ATTACH``, ``PRAGMA``, ``CALL``, ``EXPORT``..."""
    import duckdb

    if not isinstance(query, str):
        raise QueryRefusedError(f"a query is a string, not {type(query).__name__}")
    try:
        statements = (con or duckdb.connect(":memory:")).extract_statements(query)
    except duckdb.Error as exc:
        raise QueryError(f"query does not parse: {_short(exc)}") from None
    if len(statements) != 1:
        raise QueryRefusedError(f"one query at a time, got {len(statements)} statements")
    kind = statements[0].type
    if kind not in (duckdb.StatementType.SELECT, duckdb.StatementType.EXPLAIN):
        raise QueryRefusedError(
            f"catalog queries are read-only: a {kind.name} statement is refused (only SELECT, "
            "WITH, FROM, DESCRIBE, SUMMARIZE and EXPLAIN queries run)")


def _short(exc: Exception, limit: int = 400) -> str:
    text = str(exc)
    return text if len(text) <= limit else text[:limit] + "..."


def _verify_objects(cat: Catalog, rows: list[dict]) -> None:
    """Hash every object a view will read: a query never sees silently corrupt contents."""
    for row in rows:
        try:
            cat.objects.get_bytes(row["digest"])
        except CorruptObjectError:
            ref = f"{row['dataset']}/{row['name']}@{row['version']}"
            raise CorruptObjectError(f"{ref} is corrupt: its object {row['digest']} no longer hashes to "
                                     "its digest (run `pdbv catalog verify`)", digest=row["digest"]) from None
        except NotFoundError:
            ref = f"{row['dataset']}/{row['name']}@{row['version']}"
            raise NotFoundError(f"object {row['digest']} of {ref} is missing from {cat.objects_url}") from None


def run_sql(cat: Catalog, query: str, params: Sequence | None = None, *, all_versions: bool = False):
    """See :meth:`catalog.Catalog.sql`."""
    import duckdb
    import pyarrow as pa

    con = duckdb.connect(":memory:")
    try:
        check_read_only(query, con)  # before anything else runs on the connection
        snapshot = _artifact_snapshot(cat)
        return _run(cat, con, query, params, all_versions, snapshot, PARQUET)
    except duckdb.Error as exc:
        raise QueryError(f"query failed: {_short(exc)}") from None
    except pa.ArrowException as exc:
        raise QueryError(f"query result could not be read: {_short(exc)}") from None
    finally:
        con.close()


def _run(cat: Catalog, con, query: str, params, all_versions: bool, snapshot, PARQUET: str):
    """Register the views, lock the connection down, and run the checked query."""
    import pyarrow as pa

    con.register("_artifacts", snapshot)
    con.execute(
        "CREATE VIEW artifacts AS SELECT id, dataset, name, version, kind, media_type, size, "
        "digest, member, CAST(parameters AS JSON) AS parameters, CAST(metadata AS JSON) AS "
        "metadata, producer, code_version, run_id, CAST(created AS TIMESTAMPTZ) AS created, "
        "latest FROM _artifacts"
    )
    latest = "" if all_versions else " AND a.latest = 1"
    table_expr = "COALESCE(json_extract(a.metadata, '$.table'), a.kind)"
    # Only views the query names are built: reading Parquet footers of every table costs.
    wanted = [t for (t,) in cat._read(f"SELECT DISTINCT {table_expr} FROM artifacts a WHERE a.media_type = ?",
                                       (PARQUET,))
              if re.search(rf"\b{re.escape(view_name(t))}\b", query, flags=re.IGNORECASE)]
    tables: dict[str, list[dict]] = {}
    if wanted:
        marks = ",".join("?" * len(wanted))
        for table, dataset, name, version, member, digest in cat._read(
                f"SELECT {table_expr}, d.name, a.name, a.version, a.member, a.digest FROM artifacts a "
                f"JOIN datasets d ON d.id = a.dataset_id WHERE a.media_type = ?{latest} "
                f"AND {table_expr} IN ({marks})", (PARQUET, *wanted)):
            table = view_name(table)
            if _IDENT.fullmatch(table) and table != "artifacts":
                tables.setdefault(table, []).append(
                    dict(dataset=dataset, name=name, version=version, member=member, digest=digest))
    for table, rows in tables.items():
        _verify_objects(cat, rows)
        locations = {}
        for row in rows:
            locations.setdefault(cat.objects.location(row["digest"]), []).append(row)
        index = pa.table({
            "_location": [loc for loc, rs in locations.items() for _ in rs],
            "_dataset": [r["dataset"] for rs in locations.values() for r in rs],
            "_name": [r["name"] for rs in locations.values() for r in rs],
            "_version": [r["version"] for rs in locations.values() for r in rs],
            "_member": [r["member"] for rs in locations.values() for r in rs],
        })
        con.register(f"_index_{table}", index)
        raw = con.read_parquet(sorted(locations), filename=True, union_by_name=True)
        raw.create_view(f"_raw_{table}")
        con.execute(
            f'CREATE VIEW "{table}" AS SELECT i._dataset, i._name, i._version, i._member, '
            f'r.* EXCLUDE (filename) FROM "_raw_{table}" r JOIN "_index_{table}" i '
            "ON r.filename = i._location"
        )
    if "://" not in cat.objects_url:
        con.execute("SET allowed_directories = ?", [[str(cat.objects.root)]])
        con.execute("SET enable_external_access = false")
        con.execute("SET lock_configuration = true")
    relation = con.sql(query, params=list(params) if params else None)
    if relation is None:  # refused above; kept so a result-less statement cannot crash
        return pa.table({})
    # DuckDB 2 renamed arrow() to to_arrow_table().
    fetch = getattr(relation, "to_arrow_table", None) or relation.arrow
    return fetch()
