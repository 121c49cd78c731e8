"""A stage that does nothing but copy its input, for measuring runner overhead."""

from pdbv.workflows.registry import stage


@stage("bench_noop", inputs={"x": "blob"}, outputs={"y": "blob"}, version="1")
def bench_noop(*, x: bytes, params, ctx):
    """Copy the input."""
    return {"y": x}
