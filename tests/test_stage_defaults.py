"""Every parameter default has one home: the library. A stage's parameters take their
defaults from the library call they feed, and a bundled workflow overrides one only where
it says why."""

from __future__ import annotations

import dataclasses
import inspect
import re
import typing
from pathlib import Path

import pytest

from pdbv.workflows.registry import (
    _library_value,
    all_stages,
    coerce,
    library_defaults,
    library_kwargs,
)
from pdbv.workflows.spec import bundled_workflows, load_workflow

# A stage parameter named like a parameter of the library call it feeds, with its own
# default on purpose: (stage, field) -> why.
DEPARTURES = {
    ("imitate_motion", "filmstrip_frames"): "the stage's filmstrip output shows frames; a library call renders none",
}

STAGES_WITH_PARAMS = {name: d for name, d in all_stages().items() if d.params is not None}


def _owners(params: type) -> set:
    return {f.metadata["library"][0] for f in dataclasses.fields(params) if "library" in f.metadata}


def _keywords(owner) -> dict:
    if dataclasses.is_dataclass(owner):
        return {f.name: _library_value(owner, f.name) for f in dataclasses.fields(owner)
                if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING}
    return {n: p.default for n, p in inspect.signature(owner).parameters.items()
            if p.default is not inspect.Parameter.empty}


@pytest.mark.parametrize("name", sorted(STAGES_WITH_PARAMS))
def test_stage_defaults_are_the_librarys(name):
    params = STAGES_WITH_PARAMS[name].params
    instance = params()
    for field_name, value in library_defaults(params).items():
        assert getattr(instance, field_name) == value, f"{name}.{field_name}"
    # A field of its own that shadows a library keyword of the same name is drift, unless declared.
    linked = {f.name for f in dataclasses.fields(params) if "library" in f.metadata}
    for owner in _owners(params):
        keywords = _keywords(owner)
        for f in dataclasses.fields(params):
            if f.name in linked or f.name not in keywords or (name, f.name) in DEPARTURES:
                continue
            assert getattr(instance, f.name) == keywords[f.name], (
                f"{name}.{f.name} = {getattr(instance, f.name)!r}, but {owner.__qualname__} defaults it to "
                f"{keywords[f.name]!r}: take library_default({owner.__qualname__}, {f.name!r}) or declare the departure")


@pytest.mark.parametrize("name", sorted(STAGES_WITH_PARAMS))
def test_stage_defaults_build_the_librarys_defaults(name):
    """What a stage passes to each library call, at its defaults, is that call's defaults:
    keyword forwarding under the library's own names (no positional drift)."""
    params = STAGES_WITH_PARAMS[name].params
    instance = params()
    for owner in _owners(params):
        kwargs = library_kwargs(instance, owner)
        accepted = _keywords(owner)
        assert set(kwargs) <= set(accepted), f"{name}: {sorted(set(kwargs) - set(accepted))} not keywords of {owner}"
        assert {k: accepted[k] for k in kwargs} == kwargs
        if dataclasses.is_dataclass(owner):
            assert owner(**kwargs) == owner()


def test_a_shared_segmentation_length_agrees_in_the_library():
    from pdbv.derive.segmentation import KinematicCentroidParams, ZFunctionParams

    assert ZFunctionParams().min_length == KinematicCentroidParams().min_length


def test_a_default_edited_in_the_library_reaches_the_stage(monkeypatch):
    """The link is live, not a copy: the stage reads the library's default."""
    from pdbv.derive.grouping import MetaLevels

    sig = inspect.signature(MetaLevels.__init__)
    changed = sig.replace(parameters=[p.replace(default=0.123) if p.name == "c_sap" else p
                                      for p in sig.parameters.values()])
    monkeypatch.setattr(MetaLevels.__init__, "__signature__", changed, raising=False)
    assert library_defaults(STAGES_WITH_PARAMS["group_segments"].params)["meta_c_sap"] == 0.123


@pytest.mark.parametrize("workflow", sorted(bundled_workflows()))
def test_bundled_specs_override_a_default_only_with_a_reason(workflow):
    """A bundled workflow sets a parameter only to differ from the stage's default, and a
    comment on the line or in the lines just above it says why."""
    wf = load_workflow(workflow)
    lines = Path(wf.path).read_text(encoding="utf-8").splitlines()
    for spec in wf.stages.values():
        if spec.definition.params is None:
            continue
        defaults = spec.definition.params()
        for param, value in spec.params.items():
            default = getattr(defaults, param)
            # One value at a time, through the field's type (the dataclass also checks values together).
            coerced = coerce(value, typing.get_type_hints(spec.definition.params)[param], param)
            assert coerced != default, (f"{wf.path}: stage {spec.name!r} sets {param} to its default {default!r}; "
                                        "drop it (the library's default is the one home)")
            start = spec.line or 1
            at = next(i for i in range(start - 1, len(lines))
                      if re.match(rf"\s+{re.escape(param)}\s*:", lines[i]))
            block = lines[max(start, at - 6):at + 1]
            assert "#" in lines[at] or any(line.strip().startswith("#") for line in block), (
                f"{wf.path}:{at + 1}: stage {spec.name!r} overrides {param} ({default!r} -> {value!r}) without a "
                "comment saying why")
