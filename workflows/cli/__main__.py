"""``python -m pdbv.workflows.cli``: the ``pdbv`` command, where the scripts folder is not on PATH."""

from . import entry

entry()
