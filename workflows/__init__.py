"""Workflows: DAG specs, the dask runner that binds stages to catalog artifacts, and the CLI.

This is the only package that opens the catalog, calls stage functions and writes their
results back. Workflow files live in ``workflows/specs/`` (``demo``, ``ingest``); stages are
registered in :mod:`pdbv.workflows.stages` (one module per domain).
"""

from __future__ import annotations

import importlib
from typing import Any

from .errors import RunFailed, WorkflowError

# Loaded on first use, so that `pdbv --help` or `pdbv catalog ls` does not import every
# stage's libraries (scipy.signal alone is a second): name -> submodule.
_LAZY = {
    "Output": "registry", "StageContext": "registry", "StageDef": "registry", "all_stages": "registry",
    "get_stage": "registry", "stage": "registry",
    "Item": "runner", "RunResult": "runner", "execute_task": "runner", "run_workflow": "runner",
    "Workflow": "spec", "load_workflow": "spec", "parse_workflow": "spec",
}


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))

__all__ = [
    "Item", "Output", "RunFailed", "RunResult", "StageContext", "StageDef", "Workflow",
    "WorkflowError", "all_stages", "execute_task", "get_stage", "load_workflow",
    "parse_workflow", "run_workflow", "stage",
]
