"""The ingest package stays readable: no function longer than a screen."""

from __future__ import annotations

import ast
from pathlib import Path

import irdp_data.ingest

MAX_LINES = 60
PACKAGE = Path(irdp_data.ingest.__file__).parent


def _function_lengths() -> list[tuple[str, int]]:
    found = []
    for path in sorted(PACKAGE.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                start = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                found.append((f"{path.name}:{node.lineno} {node.name}", node.end_lineno - start + 1))
    return found


def test_the_scan_sees_the_package_functions():
    names = {name.split()[-1] for name, _ in _function_lengths()}
    assert {"ingest_file", "ingest_files", "select_streams", "add_arguments", "drain"} <= names


def test_no_ingest_function_is_over_60_lines():
    long = [f"{name} ({n} lines)" for name, n in _function_lengths() if n > MAX_LINES]
    assert not long, f"functions over {MAX_LINES} lines in irdp_data/ingest/: {', '.join(long)}"


def test_the_package_reexports_its_public_names():
    for name in irdp_data.ingest.__all__:
        assert getattr(irdp_data.ingest, name) is not None
    assert irdp_data.ingest.ingest_file.__module__ == "irdp_data.ingest.pipeline"
