"""Helpers the stage modules share (plain data in, plain data out)."""

from __future__ import annotations

from ..registry import StageContext


def _only(items: list, what: str):
    from pdbv.derive.errors import DeriveError

    if len(items) != 1:
        raise DeriveError(f"expected one {what} artifact, found {len(items)}: choose with dataset:KIND?name=GLOB")
    return items[0]


def _by_member(ctx: StageContext, name: str, values: list) -> dict:
    return dict(zip(ctx.input_members[name], values, strict=True))
