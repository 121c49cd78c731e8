"""Typed errors of the workflow layer."""

from __future__ import annotations


class WorkflowError(Exception):
    """An invalid workflow file, stage, parameter or input; raised before anything runs."""


class RunFailed(Exception):
    """A run stopped because a task failed: names the stage, member and error."""

    def __init__(self, message: str, *, run_id: int | None = None, failures: list | None = None):
        super().__init__(message)
        self.run_id = run_id
        self.failures = failures or []


class ArtifactDecodeError(WorkflowError):
    """An artifact's bytes (verified against its digest) that do not decode as its kind: an
    npz with object arrays, a Parquet file that is not one, JSON that does not parse."""
