"""Stages registered for the workflow tests (imported on workers via the task payload)."""

from __future__ import annotations

import json
import os
import signal
from dataclasses import dataclass

from pdbv.workflows.registry import stage


@dataclass
class ScaleParams:
    factor: float = 2.0
    fail_if_exists: str = ""   # a path: raise while it exists (a fixable failure)
    kill_once: str = ""        # a path: the first task to claim it kills its own worker process


@stage("t_parse", inputs={"source": "blob"}, outputs={"value": "json"}, version="1")
def t_parse(*, source: bytes, params, ctx):
    """Parse a number from a blob."""
    return {"value": {"member": ctx.member, "x": float(source.decode())}}


@stage("t_scale", inputs={"value": "json"}, outputs={"value": "json"}, params=ScaleParams, version="1")
def t_scale(*, value, params: ScaleParams, ctx):
    """Multiply by a factor; can fail or kill its worker on request."""
    if params.fail_if_exists and os.path.exists(params.fail_if_exists):
        raise RuntimeError(f"asked to fail for {ctx.member}")
    if params.kill_once:
        try:
            fd = os.open(params.kill_once, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            os.close(fd)
            os.kill(os.getpid(), signal.SIGKILL)
        except FileExistsError:
            pass
    return {"value": {"member": value["member"], "x": value["x"] * params.factor}}


@stage("t_sum", inputs={"values": "list[json]"}, outputs={"total": "json"}, version="1")
def t_sum(*, values, params, ctx):
    """Sum all values."""
    return {"total": {"total": sum(v["x"] for v in values), "n": len(values),
                      "members": json.dumps(sorted(v["member"] for v in values))}}


@dataclass
class CountParams:
    steps: int = 4
    pause_s: float = 0.6


@stage("t_count", inputs={"value": "json"}, outputs={"value": "json"}, params=CountParams, version="1")
def t_count(*, value, params: CountParams, ctx):
    """Count to ``steps``, telling the run how far it is after each step."""
    import time

    for k in range(params.steps):
        time.sleep(params.pause_s)
        ctx.progress(k + 1, params.steps, "steps")
    return {"value": value}
