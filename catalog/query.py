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

from .errors import QueryError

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


def run_sql(cat: Catalog, query: str, params: Sequence | None = None, *, all_versions: bool = False):
    """See :meth:`catalog.Catalog.sql`."""
    import duckdb
    import pyarrow as pa

    from .core import PARQUET

    snapshot = _artifact_snapshot(cat)
    con = duckdb.connect(":memory:")
    try:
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
        try:
            relation = con.sql(query, params=list(params) if params else None)
            if relation is None:  # a statement without a result (SET, CREATE ...)
                return pa.table({})
            # DuckDB 2 renamed arrow() to to_arrow_table().
            fetch = getattr(relation, "to_arrow_table", None) or relation.arrow
            return fetch()
        except duckdb.Error as exc:
            raise QueryError(f"query failed: {exc}") from None
    finally:
        con.close()
