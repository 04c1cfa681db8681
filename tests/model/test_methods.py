"""The methods behind one policy interface: a registry keyed by architecture, no branches on it in the
core, and no import loop among irdp_model's modules."""

from __future__ import annotations

import ast
import typing
from pathlib import Path

import pytest

import irdp_model
from irdp_data.errors import CheckpointError, ConfigError
from irdp_model.config import RunConfig
from irdp_model.methods import METHODS, method
from irdp_model.policies import ImplicitRDPPolicy, Policy, RDPPolicy, build_model, policy_class
from irdp_model.rdp import RDP

PACKAGE = Path(irdp_model.__file__).parent
ROOT = PACKAGE.parent
CORE = ["irdp_model/train.py", "irdp_model/policy.py", "irdp_model/inference.py", "irdp_model/runners.py",
        "irdp_model/train_loop.py", "irdp_model/policies/base.py", "benchmarks/inference.py",
        "tests/eval/tiny_policies.py"]  # fmt: skip


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every irdp_model module `path` imports, at any depth of the file (function-level imports and
    `importlib.import_module("...")` strings count), resolved to modules that exist."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module":
            names |= {a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)}
    return {n for n in names if n.startswith("irdp_model")}


def test_no_import_loop_among_irdp_model_modules() -> None:
    files = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {m: {n for n in _imports(p) if n in files and n != m} for m, p in files.items()}
    # a loop is a module that reaches itself
    loops = []
    for start in graph:
        seen, todo = set(), list(graph[start])
        while todo:
            m = todo.pop()
            if m == start:
                loops.append(start)
                break
            if m not in seen:
                seen.add(m)
                todo.extend(graph[m])
    assert loops == []
    assert "irdp_model.runners" in graph["irdp_model.policies.implicitrdp"]  # the scan sees the imports


def test_the_core_does_not_branch_on_the_architecture() -> None:
    for rel in CORE:
        tree = ast.parse((ROOT / rel).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Compare):
                names = [n for n in [node.left, *node.comparators] if isinstance(n, ast.Attribute)]
                assert not any(n.attr == "architecture" for n in names), (
                    f"{rel}:{node.lineno} compares the architecture"
                )


def test_every_architecture_has_one_method_and_loading_builds_its_class(tmp_path) -> None:
    literal = set(typing.get_args(typing.get_type_hints(RunConfig)["architecture"]))
    assert set(METHODS) == literal
    assert {a: method(a).policy for a in literal} == {"implicitrdp": ImplicitRDPPolicy, "rdp": RDPPolicy}
    assert all(policy_class(a) is method(a).policy for a in literal)
    assert method("rdp").folders[-1] == method("implicitrdp").folders[-1] == "last"  # the policy's checkpoint
    with pytest.raises(ConfigError, match="expected one of"):
        method("act")

    import sys

    sys.path.insert(0, str(ROOT / "tests" / "eval"))
    from tiny_policies import tiny_policy

    for variant, cls in [("implicitrdp", ImplicitRDPPolicy), ("dp", ImplicitRDPPolicy), ("rdp", RDPPolicy)]:
        policy = tiny_policy(variant)
        assert type(policy) is cls and isinstance(policy.model, RDP) == (cls is RDPPolicy)
        assert type(build_model(policy.config)) is type(policy.model)
        folder = tmp_path / variant
        folder.mkdir()
        policy.save(folder)
        assert type(Policy.load(folder)) is cls
        assert type(cls.load(folder)) is cls
    with pytest.raises(CheckpointError, match="expected a ImplicitRDPPolicy checkpoint, got architecture 'rdp'"):
        ImplicitRDPPolicy.load(tmp_path / "rdp")
