"""Workflows: DAG specs, the dask runner that binds stages to catalog artifacts, and the CLI.

This is the only package that opens the catalog, calls stage functions and writes their
results back. Workflow files live in ``workflows/specs/`` (``demo``, ``ingest``); stages are
registered in :mod:`pdbv.workflows.stages` (one module per domain).
"""

from .errors import RunFailed, WorkflowError
from .registry import Output, StageContext, StageDef, all_stages, get_stage, stage
from .runner import Item, RunResult, execute_task, run_workflow
from .spec import Workflow, load_workflow, parse_workflow

__all__ = [
    "Item", "Output", "RunFailed", "RunResult", "StageContext", "StageDef", "Workflow",
    "WorkflowError", "all_stages", "execute_task", "get_stage", "load_workflow",
    "parse_workflow", "run_workflow", "stage",
]
