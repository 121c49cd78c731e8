"""Reading YAML and TOML documents people hand us (workflow files, ``--set`` values) with
bounded cost.

A YAML document can be small and still expand without bound (aliases of aliases: the
"billion laughs"), or nest deeply enough to exhaust Python's stack. :func:`load_yaml`
composes the node graph with a depth limit, measures the expanded size of the graph
(aliases counted as often as they are used) before constructing anything, and refuses
what is over the limits with a :class:`~workflows.errors.WorkflowError` naming the source
and line.
"""

from __future__ import annotations

from typing import Any

import yaml

from .errors import WorkflowError

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

MAX_DOCUMENT_BYTES = 1 << 20   # a workflow file is a few kilobytes
MAX_DEPTH = 64                 # mappings and lists inside each other
MAX_EXPANDED_NODES = 100_000   # scalars, mappings and lists after alias expansion


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader that refuses nesting deeper than MAX_DEPTH while it composes."""

    def __init__(self, stream):
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):  # an alias adds no nesting of its own
            return super().compose_node(parent, index)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise WorkflowError(f"{mark.line + 1}: nested more than {MAX_DEPTH} levels deep")
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def _expanded_size(root: yaml.Node) -> int:
    """Nodes the document holds once every alias is expanded (iterative, memoized per node)."""
    sizes: dict[int, int] = {}
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, children_done = stack.pop()
        if id(node) in sizes:
            continue
        if isinstance(node, yaml.ScalarNode):
            sizes[id(node)] = 1
            continue
        children = [c for pair in node.value for c in pair] if isinstance(node, yaml.MappingNode) else node.value
        if not children_done:
            stack.append((node, True))
            stack.extend((c, False) for c in children if id(c) not in sizes)
            continue
        total = 1 + sum(sizes.get(id(c), 1) for c in children)
        sizes[id(node)] = total
        if total > MAX_EXPANDED_NODES:
            raise WorkflowError(f"{node.start_mark.line + 1}: expands to over {MAX_EXPANDED_NODES:,} values "
                                "(aliases of aliases?)")
    return sizes[id(root)]


def load_yaml(text: str, source: str, *, max_bytes: int = MAX_DOCUMENT_BYTES) -> Any:
    """Parse one YAML document with the limits of the module docstring.

    Raises
    ------
    WorkflowError
        ``SOURCE:LINE: reason`` for invalid YAML, a document over ``max_bytes``, nesting over
        :data:`MAX_DEPTH` or an expansion over :data:`MAX_EXPANDED_NODES`.
    """
    if len(text.encode("utf-8", "surrogatepass")) > max_bytes:
        raise WorkflowError(f"{source}: {len(text):,} characters is over the {max_bytes:,} bytes a document may have")
    loader = None
    try:
        loader = _BoundedLoader(text)  # the reader checks characters here already
        try:
            node = loader.get_single_node()
        except WorkflowError as exc:
            raise WorkflowError(f"{source}:{exc}") from None
        except RecursionError:
            raise WorkflowError(f"{source}: nested too deeply to read") from None
        if node is None:
            return None
        try:
            _expanded_size(node)
        except WorkflowError as exc:
            raise WorkflowError(f"{source}:{exc}") from None
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{source}:{mark.line + 1}" if mark is not None else source
        problem = getattr(exc, "problem", None) or str(exc)
        raise WorkflowError(f"{where}: not valid YAML: {str(problem)[:200]}") from None
    finally:
        if loader is not None:
            loader.dispose()


def load_toml(text: str, source: str, *, max_bytes: int = MAX_DOCUMENT_BYTES) -> Any:
    """Parse a TOML document (no aliases in TOML; size and depth are still bounded)."""
    if len(text.encode("utf-8", "surrogatepass")) > max_bytes:
        raise WorkflowError(f"{source}: {len(text):,} characters is over the {max_bytes:,} bytes a document may have")
    depth = max_depth = 0
    for ch in text:  # brackets and braces bound TOML's nesting (a string holding them only over-counts)
        if ch in "[{":
            depth += 1
            max_depth = max(max_depth, depth)
        elif ch in "]}":
            depth -= 1
    if max_depth > 2 * MAX_DEPTH:
        raise WorkflowError(f"{source}: nested more than {MAX_DEPTH} levels deep")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise WorkflowError(f"{source}: not valid TOML: {str(exc)[:200]}") from None
    except RecursionError:
        raise WorkflowError(f"{source}: nested too deeply to read") from None
