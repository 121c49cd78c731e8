"""How commands print: tables, JSON, CSV cells, run summaries and worker tracebacks."""

from __future__ import annotations

import json

import click
from rich.console import Console
from rich.table import Table

out = Console(soft_wrap=True)
err = Console(stderr=True, soft_wrap=True)


def print_json(value) -> None:
    click.echo(json.dumps(value, indent=2, sort_keys=True, default=str))


def data_options(json_help: str = "Print JSON.", csv_help: str = "Print CSV: one row per record (a single "
                 "record is one row), lists and objects as JSON text in their cell."):
    """``--json`` and ``--csv`` on a command, as its ``fmt`` argument (None: a table for a person)."""
    def wrap(command):
        command = click.option("--csv", "fmt", flag_value="csv", help=csv_help)(command)
        return click.option("--json", "fmt", flag_value="json", help=json_help)(command)

    return wrap


def print_data(fmt: str, value) -> None:
    """``value`` (a record, or a list of records: dicts) as JSON or CSV on stdout."""
    if fmt == "json":
        return print_json(value)
    import csv
    import io

    records = value if isinstance(value, list) else [value]
    columns: dict = {}
    for record in records:
        columns.update(dict.fromkeys(record))
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for record in records:
        writer.writerow(["" if (v := record.get(c)) is None else
                         json.dumps(v, sort_keys=True, default=str) if isinstance(v, (dict, list, tuple)) else v
                         for c in columns])
    click.echo(buf.getvalue(), nl=False)


def print_table(title: str | None, columns: list[str], rows: list[list]) -> None:
    """A table for a person at a terminal; piped into another program, tab-separated rows
    under a header row (no title, no wrapping inside a cell, tabs and newlines in values
    as spaces), which cut, awk and pandas read."""
    if not out.is_terminal:
        def tsv(values) -> str:
            return "\t".join("" if v is None else " ".join(str(v).split()) for v in values)

        click.echo("\n".join([tsv(columns), *(tsv(r) for r in rows)]))
        return
    table = Table(title=title, show_lines=False, header_style="bold")
    for c in columns:
        table.add_column(c, overflow="fold")
    for r in rows:
        table.add_row(*["" if v is None else str(v) for v in r])
    out.print(table)


def human_size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


def print_result(result, title: str) -> None:
    from ..runner import RunResult

    assert isinstance(result, RunResult)
    if result.dry_run:
        rows = [[s.stage, s.member or "-", s.status, (s.key or "")[:12]] for s in result.slots]
        print_table(f"plan: {title} on {result.dataset}", ["stage", "member", "status", "task key"], rows)
        would = sum(1 for s in result.slots if s.status == "would-run")
        out.print(f"{would} task(s) would run, {result.cached} cached.")
        return
    ran, cached, failed = result.ran, result.cached, len(result.failed)
    skipped = result.count("skipped")
    if ran == 0 and not failed:
        out.print(f"run {result.run_id}: nothing changed: 0 tasks ran, {cached} cached.")
    else:
        out.print(f"run {result.run_id} {result.status}: {ran} task(s) ran, {cached} cached"
                  + (f", {failed} failed" if failed else "") + (f", {skipped} skipped" if skipped else "")
                  + f" in {result.seconds:.1f} s.")
    for slot, artifact, warning in result.warnings():
        err.print(f"[yellow]warning:[/yellow] {slot.label} ({artifact.name}): {warning}", highlight=False,
                  soft_wrap=True)


def print_tracebacks(slots) -> None:
    """--debug: the traceback of each failed task, as it was raised on its dask worker."""
    for slot in slots:
        if getattr(slot, "traceback", None):
            err.print(f"--- traceback of {slot.label} (on its worker) ---", style="dim", highlight=False)
            err.print(slot.traceback, highlight=False, markup=False, soft_wrap=True)


def flat_for_csv(table):
    """CSV has no lists or structs: such columns become JSON text, one value a cell."""
    import pyarrow as pa

    columns = []
    for column in table.columns:
        if pa.types.is_nested(column.type):
            column = pa.array([None if v is None else json.dumps(v, default=str) for v in column.to_pylist()],
                              type=pa.string())
        columns.append(column)
    return pa.table(columns, names=table.column_names)


def cell(value):
    if isinstance(value, float):
        return f"{value:.6g}"
    return value
