"""Workflow documents and --set values with bounded cost: alias bombs, deep nesting, size
(issue "Integrity" item 7), and a fuzz campaign over the bundled workflow files."""

from __future__ import annotations

import random
import time

import pytest

from pdbv.workflows.documents import MAX_DEPTH, load_toml, load_yaml
from pdbv.workflows.errors import WorkflowError
from pdbv.workflows.spec import bundled_workflows, load_workflow, parse_override

LAUGHS = "name: x\n" + "".join(
    f"l{i}: &l{i} [" + ",".join([f"*l{i - 1}" if i else '"lol"'] * 9) + "]\n" for i in range(10)) + "stages: *l9\n"


def test_an_alias_bomb_is_refused_quickly_with_file_and_line(tmp_path):
    path = tmp_path / "laughs.yaml"
    path.write_text(LAUGHS)
    # Refused from the node graph, before anything is constructed (the expansion is never built).
    with pytest.raises(WorkflowError, match=r"laughs.yaml:\d+: expands to over"):
        load_workflow(path)


def test_twenty_thousand_levels_of_nesting_are_a_typed_error(tmp_path):
    yaml_path, toml_path = tmp_path / "deep.yaml", tmp_path / "deep.toml"
    yaml_path.write_text("name: x\nstages: " + "[" * 20000 + "]" * 20000 + "\n")
    toml_path.write_text('name = "x"\nstages = ' + "[" * 20000 + "]" * 20000 + "\n")
    with pytest.raises(WorkflowError, match=r"deep.yaml:2: nested more than"):
        load_workflow(yaml_path)
    with pytest.raises(WorkflowError, match="deep.toml: nested"):
        load_workflow(toml_path)
    assert load_yaml("[" * MAX_DEPTH + "]" * MAX_DEPTH, "ok") is not None  # the limit itself is fine


def test_oversized_documents_and_set_values_are_refused(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_text("name: x\n" + "# padding\n" * 200_000)
    with pytest.raises(WorkflowError, match="over the"):
        load_workflow(big)
    with pytest.raises(WorkflowError, match="expands to over"):
        parse_override("summary.lowpass_hz=" + LAUGHS.replace("stages: *l9\n", "v: *l9\n").replace("\n", "\n"))
    with pytest.raises(WorkflowError, match="over the"):
        parse_override("summary.lowpass_hz=" + "1" * 100_000)
    with pytest.raises(WorkflowError):
        load_toml("a = 1\n" * 200_000, "big.toml")


def _mutate(text: str, rng: random.Random) -> str:
    kind = rng.randrange(6)
    pos = rng.randrange(len(text) + 1)
    if kind == 0:
        return text[:pos]
    if kind == 1:
        return text[:pos] + rng.choice(["&a ", "*a", "*b", ": ", "- ", "[", "]", "{", "}", "\t", "!!python/object:os.system ",
                                        "<<: *a\n", "'", '"', "\x00", "\n  ", "? ", "%YAML 1.1\n", "---\n"]) + text[pos:]
    if kind == 2:
        end = min(len(text), pos + rng.randint(1, 40))
        return text[:pos] + text[end:]
    if kind == 3:  # an anchor and many aliases of it
        return "x: &a [" + ",".join(["1"] * rng.randint(1, 50)) + "]\n" + text.replace("params:", "params: *a\n  p:", 1)
    if kind == 4:
        depth = rng.randint(1, 200)
        return text[:pos] + "[" * depth + "]" * depth + text[pos:]
    return text[:pos] + chr(rng.randrange(32, 0x2FF)) + text[pos:]


def test_a_fuzz_campaign_over_the_bundled_workflows_raises_only_workflow_errors(tmp_path):
    rng = random.Random(3)
    texts = [p.read_text() for p in bundled_workflows().values()]
    counts = {"loaded": 0, "refused": 0}
    slowest = 0.0
    for i in range(600):
        text = rng.choice(texts)
        for _ in range(rng.randint(1, 3)):
            text = _mutate(text, rng)
        path = tmp_path / f"case{i % 10}.yaml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        t0 = time.perf_counter()
        try:
            load_workflow(path)
            counts["loaded"] += 1
        except WorkflowError as exc:
            assert str(exc).startswith(str(path)) or "--set" in str(exc), str(exc)[:200]
            counts["refused"] += 1
        slowest = max(slowest, time.perf_counter() - t0)
    assert counts["refused"] > 300 and counts["loaded"] > 20, counts
    assert slowest < 2.0
