"""The stage registry: a stage is one registered function.

A stage function takes its decoded inputs as keyword arguments plus ``params`` (an
instance of its parameter dataclass) and ``ctx`` (a :class:`StageContext`), and returns a
dict mapping each declared output name to a value (or an :class:`Output` carrying
metadata too). It is pure compute: the runner reads its inputs from the catalog, encodes
its outputs by kind (see :mod:`workflows.codecs`) and records them.

Registering::

    @stage("joint_features", inputs={"motion": "motion"}, outputs={"features": "features"},
           params=FeatureParams, version="1")
    def joint_features(*, motion, params, ctx):
        ...
        return {"features": table}

An input kind ``"list[motion]"`` receives every item of a fanned-out source (a gather);
``"bvh|deepmimic"`` accepts either kind.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import hashlib
import importlib.util
import inspect
import textwrap
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .errors import WorkflowError


@dataclass(frozen=True)
class StageContext:
    """What a stage may know about where it runs: the member, its inputs' descriptors
    (artifact metadata, names, kinds and digests; lists for list inputs) and, for a task of
    a ``frames_per_task`` stage, its frame range."""

    stage: str
    member: str | None
    input_metadata: Mapping[str, Any] = field(default_factory=dict)
    input_names: Mapping[str, Any] = field(default_factory=dict)
    input_kinds: Mapping[str, Any] = field(default_factory=dict)
    input_digests: Mapping[str, Any] = field(default_factory=dict)
    input_members: Mapping[str, Any] = field(default_factory=dict)
    frames: tuple[int, int] | None = None  # a batched task's frame range [start, stop)
    report_progress: Callable[[int, int, str], None] | None = field(default=None, repr=False, compare=False)

    def progress(self, done: int, total: int, unit: str = "frames") -> None:
        """Say how far this task is: the run's progress display shows ``done/total unit``
        beside the task while it runs (on a dask worker the report travels as a dask event,
        at most two a second; elsewhere it is dropped)."""
        if self.report_progress is not None:
            self.report_progress(int(done), int(total), str(unit))


@dataclass
class Output:
    """A stage output value with metadata to record on its artifact (and its media type,
    where the kind allows several, such as a ``report`` that is HTML rather than PNG)."""

    value: Any
    metadata: dict = field(default_factory=dict)
    media_type: str | None = None


@dataclass(frozen=True)
class StageDef:
    """A registered stage."""

    name: str
    func: Callable
    inputs: Mapping[str, str]
    outputs: Mapping[str, str]
    params: type | None
    version: str
    description: str

    @property
    def code_version(self) -> str:
        """The declared version plus a hash of the function's source and of the source of
        every pdbv module it uses, directly or through others: editing the stage or the
        library code under it invalidates its cached results."""
        return f"{self.version}+{_code_hash(self.func)}"

    def input_kinds(self, name: str) -> tuple[bool, tuple[str, ...]]:
        """``(is_list, accepted kinds)`` of input ``name``."""
        spec = self.inputs[name]
        is_list = spec.startswith("list[") and spec.endswith("]")
        if is_list:
            spec = spec[5:-1]
        return is_list, tuple(spec.split("|"))

    def param_fields(self) -> dict[str, dataclasses.Field]:
        return {f.name: f for f in dataclasses.fields(self.params)} if self.params else {}

    def make_params(self, values: Mapping[str, Any], where: str = "") -> Any:
        """Build the parameter dataclass from plain values, checking names and types."""
        fields = self.param_fields()
        unknown = sorted(set(values) - set(fields))
        if unknown:
            raise WorkflowError(
                f"{where}unknown parameter(s) {', '.join(unknown)} for stage {self.name!r} "
                f"(known: {', '.join(fields) or 'none'})"
            )
        if self.params is None:
            return None
        hints = typing.get_type_hints(self.params)
        coerced = {k: coerce(v, hints[k], f"{where}parameter {k!r}") for k, v in values.items()}
        try:
            return self.params(**coerced)
        except ValueError as exc:  # a parameter dataclass's own check of its values together
            raise WorkflowError(f"{where}{exc}") from None


# The packages whose code a stage's results depend on (workflows itself is plumbing).
LIBRARY_PACKAGES = ("pdbv.catalog", "pdbv.ingest", "pdbv.capture", "pdbv.derive", "pdbv.synthesize")


def _is_library(module: str) -> bool:
    return ".".join(module.split(".")[:2]) in LIBRARY_PACKAGES


@functools.cache
def _module_file(name: str) -> str | None:
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):  # ``pkg.module.function``: not a module
        return None
    return spec.origin if spec is not None and spec.origin and spec.origin.endswith(".py") else None


@functools.cache
def _imports_of(name: str) -> frozenset:
    """The library modules module ``name`` imports (absolute and relative, any depth of code)."""
    path = _module_file(name)
    if path is None:
        return frozenset()
    with open(path, encoding="utf-8") as f:
        tree = ast.parse(f.read())
    is_package = path.endswith("__init__.py")
    return frozenset(_library_imports(tree, name if is_package else name.rpartition(".")[0]))


def _library_imports(tree: ast.AST, package: str) -> set:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1] + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for n in names:
            if _is_library(n) and _module_file(n) is not None:
                out.add(n)
    return out


@functools.cache
def code_dependencies(func: Callable) -> tuple[str, ...]:
    """The library modules (``LIBRARY_PACKAGES``) a stage function uses, directly or through
    other library modules: those it imports in its body, those its module-level names come
    from, and everything they import in turn."""
    module = inspect.getmodule(func)
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(func)))
    except (OSError, TypeError, SyntaxError):
        return ()
    package = module.__name__.rpartition(".")[0] if module else ""
    todo = _library_imports(tree, package)
    for name in func.__code__.co_names:
        value = getattr(module, name, None)
        mod = getattr(value, "__module__", None) or getattr(value, "__name__", None)
        if isinstance(mod, str) and _is_library(mod) and _module_file(mod):
            todo.add(mod)
    seen: set = set()
    while todo:
        name = todo.pop()
        if name not in seen:
            seen.add(name)
            todo |= _imports_of(name) - seen
    return tuple(sorted(seen))


@functools.cache
def _code_hash(func: Callable) -> str:
    try:
        source = inspect.getsource(func)
    except (OSError, TypeError):
        source = func.__qualname__
    digest = hashlib.sha256(source.encode())
    for name in code_dependencies(func):
        with open(_module_file(name), "rb") as f:
            digest.update(name.encode() + b"\0" + f.read())
    return digest.hexdigest()[:12]


def library_default(owner: Any, name: str) -> Any:
    """A stage parameter field whose default is the library's own: ``owner``'s dataclass
    field ``name``, or the keyword ``name`` of ``owner``'s signature (a class's constructor
    or a function). The link is kept in the field's metadata (``library``), so the defaults
    have one home and a test checks every stage against it."""
    value = _library_value(owner, name)
    metadata = {"library": (owner, name)}
    if isinstance(value, (list, dict, set)):
        return field(default_factory=lambda: type(value)(value), metadata=metadata)
    return field(default=value, metadata=metadata)


def _library_value(owner: Any, name: str) -> Any:
    if dataclasses.is_dataclass(owner):
        for f in dataclasses.fields(owner):
            if f.name == name:
                if f.default is not dataclasses.MISSING:
                    return f.default
                if f.default_factory is not dataclasses.MISSING:
                    return f.default_factory()
                break
        raise TypeError(f"{owner.__qualname__} has no field {name!r} with a default")
    parameter = inspect.signature(owner).parameters.get(name)
    if parameter is None or parameter.default is inspect.Parameter.empty:
        raise TypeError(f"{owner.__qualname__} has no keyword {name!r} with a default")
    return parameter.default


def library_defaults(params: Any) -> dict[str, Any]:
    """``{field: library default}`` for the fields of stage parameter dataclass ``params``
    declared with :func:`library_default` (read from the library now)."""
    out = {}
    for f in dataclasses.fields(params):
        link = f.metadata.get("library")
        if link is not None:
            out[f.name] = _library_value(*link)
    return out


def library_kwargs(params: Any, owner: Any) -> dict[str, Any]:
    """The values of ``params`` (a stage parameter instance) whose fields come from
    ``owner``, by the owner's own names: what the stage passes to that library call."""
    out = {}
    for f in dataclasses.fields(params):
        link = f.metadata.get("library")
        if link is not None and link[0] is owner:
            out[link[1]] = getattr(params, f.name)
    return out


STAGES: dict[str, StageDef] = {}


def stage(
    name: str,
    *,
    inputs: Mapping[str, str],
    outputs: Mapping[str, str],
    params: type | None = None,
    version: str = "1",
) -> Callable[[Callable], Callable]:
    """Register a stage function under ``name`` (see the module docstring)."""

    def register(func: Callable) -> Callable:
        if name in STAGES and STAGES[name].func is not func:
            raise WorkflowError(f"stage {name!r} is registered twice")
        if params is not None and not dataclasses.is_dataclass(params):
            raise WorkflowError(f"stage {name!r}: params must be a dataclass")
        doc = inspect.getdoc(func) or ""
        STAGES[name] = StageDef(name, func, dict(inputs), dict(outputs), params, version,
                                doc.split("\n\n")[0].replace("\n", " "))
        return func

    return register


def get_stage(name: str) -> StageDef:
    """The registered stage ``name``; :class:`WorkflowError` listing the known ones if absent.

    The built-in stages register when ``pdbv.workflows.stages`` is imported (the workflow
    loader does that); the registry imports no stages itself."""
    try:
        return STAGES[name]
    except KeyError:
        raise WorkflowError(f"unknown stage {name!r} (registered: {', '.join(sorted(STAGES))})") from None


def all_stages() -> dict[str, StageDef]:
    """Every registered stage by name."""
    return dict(sorted(STAGES.items()))


def coerce(value: Any, hint: Any, what: str) -> Any:
    """Check ``value`` against a type hint, converting where it is lossless (int -> float)."""
    origin = typing.get_origin(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        return _coerce_union(value, typing.get_args(hint), what)
    if origin is typing.Literal:
        args = typing.get_args(hint)
        if value not in args:
            raise WorkflowError(f"{what} must be one of {', '.join(map(repr, args))}, got {_short_repr(value)}")
        return value
    if origin in (list, tuple) or hint in (list, tuple):
        if isinstance(value, str) or not isinstance(value, (list, tuple)):
            raise WorkflowError(f"{what} must be a list, got {_short_repr(value)}")
        args = typing.get_args(hint)
        return [coerce(v, args[0] if args else Any, what) for v in value]
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise WorkflowError(f"{what} must be a mapping, got {_short_repr(value)}")
        return dict(value)
    return _coerce_scalar(value, hint, what)


def _coerce_union(value: Any, args: tuple, what: str) -> Any:
    if value is None and type(None) in args:
        return None
    errors = []
    for arg in args:
        if arg is type(None):
            continue
        try:
            return coerce(value, arg, what)
        except WorkflowError as exc:
            errors.append(str(exc))
    raise WorkflowError(errors[0] if errors else f"{what}: {value!r} does not fit {args}")


# hint -> (accepts, what it must be); bool is refused where a number is asked (YAML's true is not 1).
_SCALARS = {
    bool: (lambda v: isinstance(v, bool), "true or false"),
    int: (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    float: (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), "a number"),
    str: (lambda v: isinstance(v, str), "a string"),
}


def _coerce_scalar(value: Any, hint: Any, what: str) -> Any:
    if hint not in _SCALARS:
        return value
    accepts, must_be = _SCALARS[hint]
    if not accepts(value):
        raise WorkflowError(f"{what} must be {must_be}, got {_short_repr(value)}")
    return float(value) if hint is float else value


def _short_repr(value: Any, limit: int = 80) -> str:
    """A value as an error message quotes it: at most ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."
