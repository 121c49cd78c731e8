"""Workflow files: named stages, their parameters and inputs, and fan-out.

A workflow is a YAML (or TOML) file::

    name: demo
    description: Joint-angle features and a z-function report for every motion.
    stages:
      features:                     # the stage's name in this workflow
        stage: joint_features       # a registered stage function
        for_each: motion            # one task per item of this input
        inputs:
          motion: dataset:motion    # every (latest) motion artifact of the dataset
        params:
          include_root: false
        retries: 1                  # optional: retries of a failed task
      report:
        stage: feature_report
        inputs:
          features: features        # all outputs of stage 'features' (a gather)

Input sources: ``dataset:KIND`` (the latest version of each artifact of that kind in the
run's dataset, one per member; ``dataset:KIND?name=GLOB`` keeps only names matching the
glob, for a dataset with several artifacts of a kind per member), ``files`` (source files given to ``pdbv ingest``), or the name of another
stage (``STAGE`` or ``STAGE.OUTPUT``). ``for_each`` names one input or a list of inputs
whose items are matched by member.

``frames_per_task: N`` splits each member of a stage's first ``for_each`` input (a dataset
artifact that records ``frames`` in its metadata, such as a ``capture-session``) into tasks
of N frames: members ``NAME+f00000-00030``, ``NAME+f00030-00060``, ... whose frame range the
stage reads from ``ctx.frames``. A stage that runs ``for_each`` over a batched stage's output
inherits its batches (an unbatched input of the same member is given to every batch), and a
stage that runs ``for_each`` over the members themselves and takes a batched stage's output
as a list gathers that member's batches in frame order.

Validation happens before anything runs: unknown stages, unknown or ill-typed parameters,
missing inputs, unknown sources, kinds that do not fit, fan-out mismatches and cycles are
reported with the file and the stage's line.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from pdbv.catalog import validate_name

from . import stages as _builtin_stages  # noqa: F401  (registers the built-in stages)
from .documents import MAX_DOCUMENT_BYTES, load_toml, load_yaml
from .errors import WorkflowError
from .registry import StageDef, get_stage

SPECS_DIR = Path(__file__).parent / "specs"
PRESETS_FILE = Path(__file__).parent / "presets.yaml"
MAX_SET_VALUE_BYTES = 64 * 1024
_STAGE_KEYS = {"stage", "inputs", "params", "for_each", "frames_per_task", "retries", "description"}


@dataclass
class StageSpec:
    """One stage of a workflow, as written (plus its registered definition)."""

    name: str
    stage: str
    inputs: dict[str, str]
    params: dict[str, Any] = field(default_factory=dict)
    for_each: list[str] = field(default_factory=list)
    retries: int = 0
    line: int | None = None
    definition: StageDef | None = None
    frames_per_task: int | None = None

    def upstream(self) -> list[str]:
        """Stages this one reads from."""
        return sorted({src.split(".")[0] for src in self.inputs.values() if not _is_external(src)})


@dataclass
class Workflow:
    """A validated workflow: stages in a runnable (topological) order."""

    name: str
    path: str
    stages: dict[str, StageSpec]
    description: str = ""
    order: list[str] = field(default_factory=list)

    def where(self, stage: str | None = None) -> str:
        spec = self.stages.get(stage) if stage else None
        line = f":{spec.line}" if spec and spec.line else ""
        return f"{self.path}{line}: " + (f"stage {stage!r}: " if stage else "")


def _is_external(source: str) -> bool:
    return source == "files" or source.startswith("dataset:")


def find_workflow(name_or_path: str | os.PathLike) -> Path:
    """A workflow file by path, or by name among the bundled ones (``demo`` -> specs/demo.yaml)."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml", ".toml") and path.exists():
        return path
    for suffix in (".yaml", ".yml", ".toml"):
        candidate = SPECS_DIR / f"{name_or_path}{suffix}"
        if candidate.exists():
            return candidate
    known = ", ".join(sorted(p.stem for p in SPECS_DIR.glob("*.y*ml")))
    raise WorkflowError(f"no workflow {str(name_or_path)!r}: not a file, and not a bundled workflow ({known})")


def bundled_workflows() -> dict[str, Path]:
    return {p.stem: p for p in sorted(SPECS_DIR.glob("*.yaml"))}


def _stage_lines(text: str) -> dict[str, int]:
    """1-based line of each stage key in a YAML workflow (for error messages); the text has
    passed :func:`load_yaml`'s limits."""
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except (yaml.YAMLError, RecursionError):
        return {}
    lines: dict[str, int] = {}
    if isinstance(root, yaml.MappingNode):
        for key, value in root.value:
            if key.value == "stages" and isinstance(value, yaml.MappingNode):
                for skey, _ in value.value:
                    lines[str(skey.value)] = skey.start_mark.line + 1
    return lines


def presets() -> dict[str, dict]:
    """The bundled parameter presets: name -> {stage function: {parameter: value}}."""
    return load_yaml(PRESETS_FILE.read_text(encoding="utf-8"), str(PRESETS_FILE)) or {}


def preset_params(wf_doc: Any, preset: str) -> dict[str, dict]:
    """``{stage name: parameters}`` that preset ``preset`` gives the stages of a workflow
    document (every stage that runs one of the preset's stage functions)."""
    known = presets()
    if preset not in known:
        raise WorkflowError(f"no preset {preset!r} (presets: {', '.join(sorted(known))})")
    stages = wf_doc.get("stages") if isinstance(wf_doc, dict) else None
    out = {}
    for sname, raw in (stages or {}).items():
        if isinstance(raw, dict) and raw.get("stage") in known[preset]:
            out[sname] = dict(known[preset][raw["stage"]])
    return out


def load_workflow(name_or_path: str | os.PathLike, overrides: Sequence[str] = (), *,
                  params: Mapping[str, Mapping[str, Any]] | None = None,
                  inputs: Mapping[str, Mapping[str, str]] | None = None,
                  rename: Mapping[str, str] | None = None, preset: str | None = None) -> Workflow:
    """Read, apply ``--set stage.param=value`` overrides, and validate a workflow.

    ``params`` and ``inputs`` set parameters and input sources of stages by their names in
    the file (plain values, as a program gives them); ``rename`` renames stages (so their
    artifacts), as the CLI names one-stage runs after what made them; ``preset`` applies a
    bundled preset (:func:`presets`) first. See :func:`parse_workflow`.
    """
    path = find_workflow(name_or_path)
    if path.stat().st_size > MAX_DOCUMENT_BYTES:
        raise WorkflowError(f"{path}: {path.stat().st_size:,} bytes is over the {MAX_DOCUMENT_BYTES:,} a workflow "
                            "file may have")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise WorkflowError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    doc = load_toml(text, str(path)) if path.suffix == ".toml" else load_yaml(text, str(path))
    lines = _stage_lines(text) if path.suffix != ".toml" else {}
    if preset:
        given = preset_params(doc, preset)
        for sname, values in (params or {}).items():
            given[sname] = {**given.get(sname, {}), **values}
        params = given
    return parse_workflow(doc, str(path), lines, overrides, params=params, inputs=inputs, rename=rename)


def _edited(doc: Any, path: str, lines: dict[str, int], params: Mapping, inputs: Mapping, rename: Mapping):
    """``doc`` with stage parameters and inputs set and stages renamed (a copy)."""
    if not isinstance(doc, dict) or not isinstance(doc.get("stages"), dict):
        return doc, lines
    stages = {name: dict(raw) if isinstance(raw, dict) else raw for name, raw in doc["stages"].items()}
    for what, edits in (("params", params), ("inputs", inputs), ("rename", rename)):
        for sname in edits:
            if sname not in stages:
                raise WorkflowError(f"{path}: no stage {sname!r} to edit ({what}; stages: {', '.join(stages)})")
    for sname, values in params.items():
        stages[sname]["params"] = {**(stages[sname].get("params") or {}), **values}
    for sname, values in inputs.items():
        stages[sname]["inputs"] = {**(stages[sname].get("inputs") or {}), **values}
    renamed = {}
    for sname, raw in stages.items():
        new = rename.get(sname, sname)
        if new in renamed:
            raise WorkflowError(f"{path}: renaming stage {sname!r} to {new!r}: that name is taken")
        renamed[new] = raw
        if sname in lines:
            lines[new] = lines.pop(sname)
    for raw in renamed.values():
        if isinstance(raw, dict) and isinstance(raw.get("inputs"), dict):
            raw["inputs"] = {k: _renamed_source(v, rename) for k, v in raw["inputs"].items()}
    return {**doc, "stages": renamed}, lines


def _renamed_source(source: Any, rename: Mapping[str, str]) -> Any:
    if not isinstance(source, str) or _is_external(source):
        return source
    up, dot, output = source.partition(".")
    return rename.get(up, up) + dot + output


def parse_override(text: str) -> tuple[str, str, Any]:
    """``stage.param=value`` -> (stage, param, value); the value is read as YAML (``1``, ``true``, ``[a, b]``)."""
    key, eq, raw = text.partition("=")
    stage_name, dot, param = key.strip().partition(".")
    if not eq or not dot or not stage_name or not param:
        raise WorkflowError(f"--set expects stage.param=value, got {text!r}")
    try:
        value = load_yaml(raw, f"--set {key.strip()}", max_bytes=MAX_SET_VALUE_BYTES) if raw.strip() else ""
    except WorkflowError as exc:
        if "not valid YAML" not in str(exc):
            raise
        value = raw  # not YAML: the text as it is
    return stage_name, param, value


def parse_workflow(doc: Any, path: str, lines: Mapping[str, int] | None = None,
                   overrides: Sequence[str] = (), *, params: Mapping[str, Mapping[str, Any]] | None = None,
                   inputs: Mapping[str, Mapping[str, str]] | None = None,
                   rename: Mapping[str, str] | None = None) -> Workflow:
    """Validate a workflow document (already parsed from YAML/TOML), with the edits of
    :func:`load_workflow` applied first (they are validated like the file's own text)."""
    lines = dict(lines or {})
    if params or inputs or rename:
        doc, lines = _edited(doc, path, lines, params or {}, inputs or {}, rename or {})
    if not isinstance(doc, dict):
        raise WorkflowError(f"{path}: a workflow file is a mapping with 'name' and 'stages'")
    unknown_top = sorted(set(doc) - {"name", "description", "stages"})
    if unknown_top:
        raise WorkflowError(f"{path}: unknown key(s) {', '.join(unknown_top)} (expected name, description, stages)")
    name = doc.get("name") or Path(path).stem
    try:
        validate_name(name, "workflow")
    except ValueError as exc:
        raise WorkflowError(f"{path}: {exc}") from None
    raw_stages = doc.get("stages")
    if not isinstance(raw_stages, dict) or not raw_stages:
        raise WorkflowError(f"{path}: 'stages' must be a non-empty mapping of stage names")
    stages: dict[str, StageSpec] = {}
    for sname, raw in raw_stages.items():
        where = f"{path}:{lines[sname]}: " if sname in lines else f"{path}: "
        stages[str(sname)] = _stage_spec(sname, raw, where, lines.get(sname))
    wf = Workflow(name, path, stages, str(doc.get("description") or ""))
    for text in overrides:
        _apply_override(stages, text, path)
    _validate(wf)
    return wf


def _stage_spec(sname: Any, raw: Any, where: str, line: int | None) -> StageSpec:
    """One stage as written, checked for shape (its function and kinds are checked later)."""
    try:
        validate_name(str(sname), "stage")
    except ValueError as exc:
        raise WorkflowError(f"{where}{exc}") from None
    if "." in str(sname):
        raise WorkflowError(f"{where}stage name {sname!r} must not contain '.'")
    if not isinstance(raw, dict) or "stage" not in raw:
        raise WorkflowError(f"{where}stage {sname!r} needs a 'stage:' naming a registered stage function")
    extra = sorted(set(raw) - _STAGE_KEYS)
    if extra:
        raise WorkflowError(f"{where}stage {sname!r}: unknown key(s) {', '.join(extra)} "
                            f"(expected {', '.join(sorted(_STAGE_KEYS))})")
    for_each = raw.get("for_each") or []
    if isinstance(for_each, str):
        for_each = [for_each]
    retries = raw.get("retries", 0)
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise WorkflowError(f"{where}stage {sname!r}: retries must be a non-negative integer")
    inputs = raw.get("inputs") or {}
    params = raw.get("params") or {}
    if not isinstance(inputs, dict) or not isinstance(params, dict):
        raise WorkflowError(f"{where}stage {sname!r}: 'inputs' and 'params' must be mappings")
    batch = raw.get("frames_per_task")
    if batch is not None and (isinstance(batch, bool) or not isinstance(batch, int) or batch < 1):
        raise WorkflowError(f"{where}stage {sname!r}: frames_per_task must be a positive integer")
    if batch is not None and not for_each:
        raise WorkflowError(f"{where}stage {sname!r}: frames_per_task splits the members of for_each; add one")
    return StageSpec(str(sname), str(raw["stage"]), {str(k): str(v) for k, v in inputs.items()}, dict(params),
                     [str(x) for x in for_each], retries, line, frames_per_task=batch)


def _apply_override(stages: dict[str, StageSpec], text: str, path: str) -> None:
    """One ``--set stage.param=value``."""
    sname, param, value = parse_override(text)
    if sname not in stages:
        raise WorkflowError(f"--set {text}: no stage {sname!r} in {path} (stages: {', '.join(stages)})")
    if param == "frames_per_task":  # a key of the stage, not a parameter of its function
        if stages[sname].frames_per_task is None or isinstance(value, bool) or not isinstance(value, int) \
                or value < 1:
            raise WorkflowError(f"--set {text}: frames_per_task takes a positive integer, on a stage that "
                                "already runs in frame batches")
        stages[sname].frames_per_task = value
        return
    stages[sname].params[param] = value


def _validate(wf: Workflow) -> None:
    for spec in wf.stages.values():
        _check_stage(wf, spec)
    wf.order = _toposort(wf)
    # Kinds and fan-out along stage edges, now that every definition is known.
    for sname in wf.order:
        _check_edges(wf, wf.stages[sname])


def _check_stage(wf: Workflow, spec: StageSpec) -> None:
    """A stage against its registered function: parameters, inputs, for_each, sources."""
    where = wf.where(spec.name)
    try:
        spec.definition = get_stage(spec.stage)
    except WorkflowError as exc:
        raise WorkflowError(f"{where}{exc}") from None
    definition = spec.definition
    definition.make_params(spec.params, where)
    missing = sorted(set(definition.inputs) - set(spec.inputs))
    if missing:
        raise WorkflowError(f"{where}missing input(s) {', '.join(missing)} for stage function {spec.stage!r}")
    extra = sorted(set(spec.inputs) - set(definition.inputs))
    if extra:
        raise WorkflowError(f"{where}stage function {spec.stage!r} has no input(s) {', '.join(extra)} "
                            f"(inputs: {', '.join(definition.inputs)})")
    for fe in spec.for_each:
        if fe not in spec.inputs:
            raise WorkflowError(f"{where}for_each names {fe!r}, which is not one of its inputs")
    if spec.frames_per_task and not _is_external(spec.inputs[spec.for_each[0]]):
        raise WorkflowError(f"{where}frames_per_task needs its first for_each input from the dataset (whose "
                            "artifacts record their frame counts); a stage after it inherits its batches")
    for input_name, source in spec.inputs.items():
        _check_source(wf, spec, input_name, source)


def _check_source(wf: Workflow, spec: StageSpec, input_name: str, source: str) -> None:
    where = wf.where(spec.name)
    _, kinds = spec.definition.input_kinds(input_name)
    if source == "files":
        return
    if source.startswith("dataset:"):
        kind, _, query = source[len("dataset:"):].partition("?")
        if query and not query.startswith("name="):
            raise WorkflowError(f"{where}input {input_name!r}: {source!r}: the only selector is ?name=GLOB")
        if kind not in kinds:
            raise WorkflowError(f"{where}input {input_name!r} takes {'|'.join(kinds)}, but {source!r} gives {kind}")
        return
    up = source.partition(".")[0]
    if up not in wf.stages:
        raise WorkflowError(f"{where}input {input_name!r} reads {source!r}: no such stage "
                            f"(stages: {', '.join(wf.stages)}; or use dataset:KIND)")
    if up == spec.name:
        raise WorkflowError(f"{where}input {input_name!r} reads the stage itself (a cycle)")


def _check_edges(wf: Workflow, spec: StageSpec) -> None:
    """The kinds a stage's inputs receive from upstream stages, and fan-out against for_each."""
    sname = spec.name
    for input_name, source in spec.inputs.items():
        if _is_external(source):
            continue
        up, _, output = source.partition(".")
        up_def = wf.stages[up].definition
        if not output:
            if len(up_def.outputs) != 1:
                raise WorkflowError(f"{wf.where(sname)}input {input_name!r}: stage {up!r} has outputs "
                                    f"{', '.join(up_def.outputs)}; name one as {up}.OUTPUT")
            output = next(iter(up_def.outputs))
        if output not in up_def.outputs:
            raise WorkflowError(f"{wf.where(sname)}input {input_name!r}: stage {up!r} has no output {output!r}")
        kind = up_def.outputs[output]
        _, kinds = spec.definition.input_kinds(input_name)
        if kind not in kinds:
            raise WorkflowError(f"{wf.where(sname)}input {input_name!r} takes {'|'.join(kinds)}, "
                                f"but {source!r} gives {kind}")
    for input_name in spec.inputs:
        is_list, _ = spec.definition.input_kinds(input_name)
        fanned = fans_out(wf, sname, input_name)
        if input_name in spec.for_each:
            if is_list:
                raise WorkflowError(f"{wf.where(sname)}for_each over {input_name!r}, but the stage takes a list there")
            if not fanned:
                raise WorkflowError(f"{wf.where(sname)}for_each over {input_name!r}, which has one item")
        elif fanned and not is_list:
            raise WorkflowError(f"{wf.where(sname)}input {input_name!r} has one item per member; "
                                f"add 'for_each: {input_name}' (the stage takes one {spec.definition.inputs[input_name]})")


def fans_out(wf: Workflow, sname: str, input_name: str) -> bool:
    """Whether input ``input_name`` of stage ``sname`` carries one item per member."""
    source = wf.stages[sname].inputs[input_name]
    if _is_external(source):
        return True
    return bool(wf.stages[source.split(".")[0]].for_each)


def _toposort(wf: Workflow) -> list[str]:
    order: list[str] = []
    state: dict[str, int] = {}

    def visit(name: str, trail: list[str]) -> None:
        if state.get(name) == 2:
            return
        if state.get(name) == 1:
            cycle = " -> ".join([*trail[trail.index(name):], name])
            raise WorkflowError(f"{wf.where(name)}cycle: {cycle}")
        state[name] = 1
        for up in wf.stages[name].upstream():
            visit(up, [*trail, name])
        state[name] = 2
        order.append(name)

    for name in wf.stages:
        visit(name, [])
    return order
