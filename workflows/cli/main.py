"""The ``pdbv`` command group: global options, the catalog it works on, and how errors end a command."""

from __future__ import annotations

import logging
import os
import sys
import traceback

import click

from pdbv.catalog import Catalog, CatalogError

from ..errors import RunFailed, WorkflowError
from .render import err

DEFAULT_CATALOG = ".pdbv"
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_SHORT = 3  # the command ran but its result is short of what was asked (a synthesis dead end)


class Context:
    """What every command knows: the catalog location and --debug."""

    def __init__(self, catalog: str | None, debug: bool):
        self.catalog_location = catalog
        self.debug = debug

    @property
    def location(self) -> str:
        return self.catalog_location or os.environ.get("PDBV_CATALOG") or DEFAULT_CATALOG

    def open(self, create: bool = False) -> Catalog:
        """The catalog; reading commands refuse one that does not exist (a typo in --catalog
        must not answer with an empty catalog), writing commands (``create``) make it and say so."""
        from pdbv.catalog import NotFoundError

        try:
            return Catalog(self.location, create=False)
        except NotFoundError:
            if not create:
                raise
        cat = Catalog(self.location, create=True)
        err.print(f"created catalog {cat.root}", style="dim", highlight=False)
        return cat

    def get_command(self, ref: str, folder: str = "pdbv-reports") -> str:
        """The command that copies artifact ``ref`` out as a file a person can open."""
        prefix = "pdbv" if self.catalog_location is None else f"pdbv --catalog {self.location}"
        return f"{prefix} catalog get {ref} -o {folder}/{ref.split('/')[0]}/"


pass_ctx = click.make_pass_decorator(Context)


def known_errors() -> tuple[type[BaseException], ...]:
    """The errors a command ends with as one clear line (every package's typed errors):
    anything else is a bug and shows its type."""
    from pdbv.capture.errors import CaptureError
    from pdbv.derive.errors import DeriveError
    from pdbv.ingest import IngestError
    from pdbv.synthesize.errors import SynthesizeError

    return (CatalogError, WorkflowError, RunFailed, IngestError, CaptureError, DeriveError, SynthesizeError, OSError)


class PdbvGroup(click.Group):
    """Runs a command and turns known errors into one clear line and a non-zero exit."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.exceptions.Abort, click.ClickException):
            raise
        except Exception as exc:
            debug = isinstance(ctx.obj, Context) and ctx.obj.debug
            if debug:
                traceback.print_exc()
            prefix = "" if isinstance(exc, known_errors()) else f"{type(exc).__name__}: "
            err.print(f"[bold red]pdbv: error:[/bold red] {prefix}{exc}", highlight=False, markup=True, soft_wrap=True)
            if not debug:
                err.print("(run with --debug for the traceback)", style="dim")
            sys.exit(EXIT_USAGE if isinstance(exc, WorkflowError) else EXIT_FAILED)


@click.group(cls=PdbvGroup, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.option("--catalog", "catalog", metavar="PATH", default=None,
              help="Catalog directory. Default: $PDBV_CATALOG, else ./.pdbv")
@click.option("--debug", is_flag=True, help="Log everything and show tracebacks on errors.")
@click.option("-v", "--verbose", is_flag=True, help="Log progress details (INFO).")
@click.version_option(package_name="pdbv")
@click.pass_context
def main(ctx: click.Context, catalog: str | None, debug: bool, verbose: bool) -> None:
    """pdbv: performance-derived behavior vocabularies from motion capture.

    Ingest motion (BVH files, DeepMimic clips), run workflow DAGs over datasets as dask
    tasks, and query every artifact they produce, versioned with its lineage, in a catalog.

    \b
    Start here:
      pdbv demo                                 ingest the bundled CMU samples, run the demo
      pdbv ingest data/ --dataset mocap         normalize your BVH files into a dataset
      pdbv run demo --dataset mocap             run a workflow over it
      pdbv catalog ls mocap                     what is in the catalog
      pdbv catalog query "SELECT * FROM motion_summary"
    """
    level = logging.DEBUG if debug else logging.INFO if verbose else logging.WARNING
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    if not debug:
        # dask configures its loggers when it is first imported; this must come before that.
        os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "error")
    ctx.obj = Context(catalog, debug)


def entry() -> None:
    """The `pdbv` console script: ``main``, then an exit that skips interpreter teardown.

    A command that had finished and printed its output still died with SIGABRT
    ("terminate called without an active exception") in about one of a few hundred runs:
    a native thread pool (pyarrow's) torn down during interpreter shutdown. Everything a
    command writes is committed or closed before it returns, so nothing needs that teardown.
    """
    try:
        main(standalone_mode=True)
        code = 0
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)

