"""The ``pdbv`` command line: one module per command group, output rendering in
:mod:`.render`; importing the package registers every command on :data:`main`."""

from . import capture, catalog, demo, ingest, run, synthesize, view, vocab  # noqa: F401  (register the commands)
from .main import entry, main

__all__ = ["entry", "main"]
