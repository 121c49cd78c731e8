"""`pdbv catalog`: artifacts, versions, lineage, integrity, tags and SQL."""

from __future__ import annotations

import json
import sys

import click

from pdbv.catalog import Catalog, parse_ref
from pdbv.catalog.objects import GC_GRACE_S

from ..errors import WorkflowError
from .main import EXIT_FAILED, Context, main, pass_ctx
from .render import (
    cell,
    data_options,
    err,
    flat_for_csv,
    human_size,
    out,
    print_data,
    print_table,
)


@main.group("catalog")
def catalog_group():
    """Inspect and maintain the catalog: artifacts, versions, lineage, integrity, SQL."""


@catalog_group.command("init")
@click.option("--objects", metavar="URL", help="Object store (a path or fsspec URL such as s3://bucket/prefix).")
@pass_ctx
def catalog_init(ctx: Context, objects):
    """Create a catalog (at --catalog, $PDBV_CATALOG or ./.pdbv)."""
    cat = Catalog(ctx.location, objects=objects, create=True)
    out.print(f"catalog at {cat.root} (objects: {cat.objects_url})")


@catalog_group.command("datasets")
@data_options()
@pass_ctx
def catalog_datasets(ctx: Context, fmt):
    """List datasets with their artifact counts."""
    ds = ctx.open().datasets()
    if fmt:
        return print_data(fmt, ds)
    print_table(None, ["dataset", "artifacts", "created", "description"],
           [[d["name"], d["artifacts"], d["created"][:19], d["description"]] for d in ds])


def _parse_where(items) -> dict:
    where = {}
    for text in items:
        key, eq, value = text.partition("=")
        if not eq:
            raise click.BadParameter(f"expected KEY=VALUE, got {text!r}", param_hint="--where")
        from ..documents import load_yaml

        try:
            parsed = load_yaml(value, f"--where {key.strip()}", max_bytes=4096) if value.strip() else ""
        except WorkflowError as exc:
            if "not valid YAML" not in str(exc):
                raise
            parsed = value
        if isinstance(parsed, (dict, list)):  # a filter compares with one value
            parsed = value
        where[key.strip()] = parsed
    return where


@catalog_group.command("ls")
@click.argument("dataset", required=False)
@click.option("--kind", help="Only artifacts of this kind (bvh, motion, features, table, report, ...).")
@click.option("--name", help="Only artifacts with this name.")
@click.option("--member", help="Only artifacts of this dataset member (clip).")
@click.option("--where", multiple=True, metavar="KEY=VALUE",
              help="Metadata filter (label=walk), or param.NAME=VALUE on parameters. Repeatable.")
@click.option("--all-versions", is_flag=True, help="Every version, not only the latest.")
@click.option("--limit", type=click.IntRange(1), help="At most this many rows.")
@data_options()
@pass_ctx
def catalog_ls(ctx: Context, dataset, kind, name, member, where, all_versions, limit, fmt):
    """List artifacts (latest versions), optionally of one DATASET and filtered.

    \b
    Examples:
      pdbv catalog ls cmu-sample --kind motion
      pdbv catalog ls --where label=walk --where style=happy
    """
    arts = ctx.open().ls(dataset, kind=kind, name=name, member=member, all_versions=all_versions,
                         where=_parse_where(where), limit=limit)
    if fmt:
        return print_data(fmt, [a.to_dict() for a in arts])
    print_table(None, ["artifact", "kind", "size", "created", "producer"],
           [[a.ref, a.kind, human_size(a.size), a.created[:19], a.producer or ""] for a in arts])


@catalog_group.command("show")
@click.argument("ref")
@data_options()
@pass_ctx
def catalog_show(ctx: Context, ref, fmt):
    """Show one artifact: metadata, parameters, digest, location, parents and tags."""
    cat = ctx.open()
    art = cat.get(ref)
    parents = cat.parents(art)
    tags = [t["tag"] for t in cat.tags(art.dataset, art.name) if t["version"] == art.version]
    if fmt:
        return print_data(fmt, dict(**art.to_dict(), location=cat.location(art), tags=tags,
                          parents=[dict(ref=p.ref, role=r) for p, r in parents]))
    out.print(f"[bold]{art.ref}[/bold]  ({art.kind}, {art.media_type}, {human_size(art.size)})")
    out.print(f"digest    sha256:{art.digest}")
    out.print(f"location  {cat.location(art)}")
    out.print(f"created   {art.created}" + (f" by run {art.run_id}" if art.run_id else ""))
    if art.producer:
        out.print(f"producer  {art.producer} (code {art.code_version})")
    if tags:
        out.print(f"tags      {', '.join(tags)}")
    for p, role in parents:
        out.print(f"parent    {p.ref} ({role})")
    if art.parameters:
        out.print("parameters " + json.dumps(art.parameters, sort_keys=True))
    if art.metadata:
        out.print("metadata  " + json.dumps(art.metadata, sort_keys=True, default=str), soft_wrap=True)


@catalog_group.command("get")
@click.argument("ref")
@click.option("-o", "--output", default=".", show_default=True, type=click.Path(),
              help="A file to write, or a folder to write NAME.EXT into (the extension from the media type).")
@click.option("--force", is_flag=True, help="Replace an existing file.")
@pass_ctx
def catalog_get(ctx: Context, ref, output, force):
    """Copy an artifact out of the catalog as an ordinary file: a picture as .png, a table as
    .parquet, arrays as .npz, a session or rollout as .mcap, a source as .bvh. Its bytes are
    checked against the recorded sha256 first; nothing is written if they do not match.

    \b
    Examples:
      pdbv catalog get cmu-131/groups.report -o reports/      # reports/groups.report.png
      pdbv catalog get cmu-131/131_01.motion@1 -o take.parquet
    """
    import os
    from pathlib import Path

    from pdbv.catalog.media import file_extension

    cat = ctx.open()
    art = cat.get(ref)
    target = Path(output)
    if target.is_dir() or output.endswith(("/", os.sep)):
        target = target / f"{art.name}{file_extension(art.media_type)}"
    if target.exists() and not force:
        raise click.UsageError(f"{target} exists (--force replaces it)")
    data = cat.get_bytes(art)  # verified: a corrupt object raises before anything is written
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp{os.getpid()}")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    out.print(f"wrote {target} ({art.ref}, {art.media_type}, {human_size(len(data))})", highlight=False,
              soft_wrap=True)


@catalog_group.command("log")
@click.argument("ref")
@data_options()
@pass_ctx
def catalog_log(ctx: Context, ref, fmt):
    """Every version of artifact REF (dataset/name), oldest first."""
    dataset, name, _ = parse_ref(ref)
    cat = ctx.open()
    arts = cat.log(dataset, name)
    tags: dict[int, list[str]] = {}
    for t in cat.tags(dataset, name):
        tags.setdefault(t["version"], []).append(t["tag"])
    if fmt:
        return print_data(fmt, [dict(**a.to_dict(), tags=tags.get(a.version, [])) for a in arts])
    print_table(f"{dataset}/{name}", ["version", "created", "digest", "size", "run", "tags"],
           [[a.version, a.created[:19], a.digest[:12], human_size(a.size), a.run_id or "",
             ", ".join(tags.get(a.version, []))] for a in arts])


@catalog_group.command("lineage")
@click.argument("ref")
@click.option("--down", is_flag=True, help="Descendants (what was made from REF) instead of ancestors.")
@click.option("--depth", type=click.IntRange(1), help="At most this many edges away.")
@data_options()
@pass_ctx
def catalog_lineage(ctx: Context, ref, down, depth, fmt):
    """What REF was made from (or, with --down, what was made from it), as a tree."""
    cat = ctx.open()
    art = cat.get(ref)
    edges = cat.lineage(art, direction="down" if down else "up", depth=depth)
    if fmt:
        return print_data(fmt, [dict(ref=e["artifact"].ref, role=e["role"], depth=e["depth"], via=e["via"]) for e in edges])
    from rich.tree import Tree

    tree = Tree(f"[bold]{art.ref}[/bold] ({art.kind})")
    nodes = {art.id: tree}
    for e in edges:
        parent = nodes.get(e["via"], tree)
        a = e["artifact"]
        nodes.setdefault(a.id, parent.add(f"{a.ref} ({a.kind}) [dim]as {e['role']}[/dim]"))
    out.print(tree)


@catalog_group.command("verify")
@data_options()
@pass_ctx
def catalog_verify(ctx: Context, fmt):
    """Rehash every object; report missing or corrupt ones (exit 1 if any)."""
    cat = ctx.open()
    report = cat.verify()
    if fmt:
        print_data(fmt, dict(ok=report.ok, checked=report.checked, missing=report.missing, corrupt=report.corrupt,
                   temporaries=report.stale_temporaries))
    else:
        for m in report.missing:
            err.print(f"[red]missing[/red] {m['digest']} ({', '.join(m['artifacts'])})", highlight=False)
        for c in report.corrupt:
            err.print(f"[red]corrupt[/red] {c['digest']} ({', '.join(c['artifacts'])})", highlight=False)
        status = "ok" if report.ok else "PROBLEMS"
        out.print(f"verify {status}: {report.checked} object(s) checked, {len(report.missing)} missing, "
                  f"{len(report.corrupt)} corrupt; {len(report.stale_temporaries)} temporary file(s) "
                  "(removed by gc).")
    if not report.ok:
        sys.exit(EXIT_FAILED)


@catalog_group.command("gc")
@click.option("--apply", is_flag=True, help="Delete for real (default: a dry run listing what would go).")
@click.option("--grace", "grace_s", type=click.FloatRange(0), default=GC_GRACE_S, show_default=True,
              metavar="SECONDS", help="Keep unreferenced objects written or re-used this recently: they may "
              "belong to a commit in flight (an ingest or run still going).")
@data_options()
@pass_ctx
def catalog_gc(ctx: Context, apply, grace_s, fmt):
    """Remove objects no artifact references (dry run unless --apply); deletions are logged.

    Safe while ingests and runs are going: an object younger than --grace is never taken,
    and each deletion is re-checked under the catalog's write lock.
    """
    report = ctx.open().gc(dry_run=not apply, grace_s=grace_s)
    if fmt:
        return print_data(fmt, dict(dry_run=report.dry_run, unreferenced=report.unreferenced, bytes=report.bytes,
                          temporaries=report.temporaries))
    verb = "would remove" if report.dry_run else "removed"
    out.print(f"gc {verb} {len(report.unreferenced)} unreferenced object(s) ({human_size(report.bytes)}) and "
              f"{len(report.temporaries)} stale temporary file(s)." + (" Run with --apply to delete." if report.dry_run else ""))


@catalog_group.command("tag")
@click.argument("ref")
@click.argument("tag")
@click.option("--delete", is_flag=True, help="Remove TAG from the artifact instead.")
@pass_ctx
def catalog_tag(ctx: Context, ref, tag, delete):
    """Point TAG at artifact version REF (tags are the only mutable pointers).

    \b
    Example:
      pdbv catalog tag cmu-sample/summary@2 reviewed
      pdbv catalog show cmu-sample/summary@reviewed
    """
    cat = ctx.open()
    if delete:
        dataset, name, _ = parse_ref(ref)
        cat.untag(dataset, name, tag)
        out.print(f"removed tag {tag} from {dataset}/{name}")
    else:
        art = cat.tag(ref, tag)
        out.print(f"{art.dataset}/{art.name}@{tag} -> version {art.version}")


@catalog_group.command("query")
@click.argument("sql")
@click.option("--param", "params", multiple=True, metavar="VALUE", help="A value for a ? placeholder. Repeatable.")
@click.option("--all-versions", is_flag=True, help="Table views over every version, not only the latest.")
@data_options(json_help="Rows as JSON.")
@click.option("--limit", type=click.IntRange(1), default=200, show_default=True, help="Rows to print (table output).")
@pass_ctx
def catalog_query(ctx: Context, sql, params, all_versions, fmt, limit):
    """Run DuckDB SQL over the catalog: `artifacts` and one view per table kind.

    Views: `artifacts` (every version: dataset, name, version, kind, digest, member,
    parameters and metadata as JSON, latest), and a view per tabular artifact table
    (motion, features, motion_summary, ...) over the latest versions, with _dataset, _name,
    _version and _member columns. Queries are read-only: one SELECT (WITH, FROM, DESCRIBE,
    SUMMARIZE, EXPLAIN) statement, reading only the catalog's objects, each verified
    against its digest; COPY, CREATE, SET, ATTACH and the like are refused before they run.

    \b
    Examples:
      pdbv catalog query "SELECT kind, count(*) FROM artifacts GROUP BY kind"
      pdbv catalog query "SELECT clip, seconds, z_mean FROM motion_summary ORDER BY z_mean DESC"
      pdbv catalog query "SELECT name FROM artifacts WHERE metadata->>'label' = ?" --param walk
    """
    table = ctx.open().sql(sql, list(params), all_versions=all_versions)
    if fmt == "json":
        return print_data(fmt, table.to_pylist())
    if fmt == "csv":  # typed by the query's schema, not by the first row's Python values
        import pyarrow.csv as pacsv

        buf = __import__("io").BytesIO()
        pacsv.write_csv(flat_for_csv(table), buf)
        return click.echo(buf.getvalue().decode(), nl=False)
    rows = table.slice(0, limit).to_pylist()
    print_table(None, table.column_names, [[cell(r[c]) for c in table.column_names] for r in rows])
    if table.num_rows > limit:
        out.print(f"({table.num_rows} rows; {limit} shown: use --limit, --csv or --json)")
