"""The floors, bottom up irdp_data < irdp_model < viewer < pipelines: a module names only modules of
its own floor or below, whether by an import statement, `importlib` or a module path in a string
(what `lint-imports` cannot see), and the ground floor loads no upper floor at run time."""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FLOORS = ("irdp_data", "irdp_model", "viewer", "pipelines")  # bottom up
_MODULE_PATH = re.compile(rf"^({'|'.join(FLOORS)})(\.[A-Za-z_]\w*)*$")
# Heavy stacks an extra brings: the ground floor must run without them.
_EXTRAS = ("torch", "mujoco", "rerun", "matplotlib", "zmq")


def _named_modules(tree: ast.AST) -> list[tuple[int, str]]:
    """Every project module a file names: import statements (at any depth) and string constants
    that are a module path (`importlib.import_module("viewer.cli")`, a table of subcommands)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and _MODULE_PATH.match(node.value):
            found.append((node.lineno, node.value))
    return [(line, name) for line, name in found if name.split(".")[0] in FLOORS]


def upward_references(root: Path = REPO) -> list[str]:
    bad = []
    for floor, package in enumerate(FLOORS):
        for path in sorted((root / package).rglob("*.py")):
            for line, name in _named_modules(ast.parse(path.read_text(), filename=str(path))):
                if FLOORS.index(name.split(".")[0]) > floor:
                    bad.append(f"{path.relative_to(root)}:{line} names {name}")
    return bad


def test_no_module_names_a_floor_above_its_own():
    assert upward_references() == []


def test_the_scan_sees_an_upward_name_in_a_string_and_in_importlib(tmp_path: Path):
    for package in FLOORS:
        (tmp_path / package).mkdir()
    (tmp_path / "irdp_data" / "a.py").write_text('SUB = {"viz": "viewer.cli"}\n')
    (tmp_path / "irdp_model" / "b.py").write_text('import importlib\nm = importlib.import_module("pipelines.demo")\n')
    (tmp_path / "viewer" / "c.py").write_text("def f():\n    from pipelines import evaluate\n")
    (tmp_path / "pipelines" / "d.py").write_text('import irdp_data.cli\nNAME = "viewer.cli"\n')
    assert upward_references(tmp_path) == [
        "irdp_data/a.py:1 names viewer.cli",
        "irdp_model/b.py:2 names pipelines.demo",
        "viewer/c.py:2 names pipelines",
    ]


_IMPORT_EVERY_MODULE = """
import importlib, json, pkgutil, sys
import irdp_data
names = [m.name for m in pkgutil.walk_packages(irdp_data.__path__, "irdp_data.")]
for name in names:
    importlib.import_module(name)
print(json.dumps({"modules": names, "loaded": sorted(sys.modules)}))
"""

_CLI_HELP = """
import contextlib, io, json, sys
from pipelines.data_cli import main
with contextlib.redirect_stdout(io.StringIO()) as out:
    try:
        main(["--help"])
    except SystemExit:
        pass
print(json.dumps({"help": out.getvalue(), "loaded": sorted(sys.modules)}))
"""


def _run(code: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env={**os.environ}, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def _above_the_ground(loaded: list[str]) -> list[str]:
    return [m for m in loaded if m.split(".")[0] in (*FLOORS[1:], *_EXTRAS)]


def test_no_irdp_data_module_loads_an_upper_floor_or_an_extra():
    found = _run(_IMPORT_EVERY_MODULE)
    assert {"irdp_data.ingest.pipeline", "irdp_data.store", "irdp_data.readers.base"} <= set(found["modules"])
    assert _above_the_ground(found["loaded"]) == []


def test_irdp_data_help_lists_viz_without_loading_the_viewer_stack_or_torch():
    found = _run(_CLI_HELP)
    assert "ingest" in found["help"] and "viz" in found["help"]
    assert [m for m in found["loaded"] if m.split(".")[0] in ("torch", "irdp_model", "rerun")] == []


def test_the_check_sees_an_upper_floor_when_one_loads():
    found = _run("import json, sys, irdp_model.windows; print(json.dumps({'loaded': sorted(sys.modules)}))")
    assert {"torch", "irdp_model"} <= set(_above_the_ground(found["loaded"]))
