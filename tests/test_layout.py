"""The code stays readable: no function longer than a screen, anywhere in the tree."""

from __future__ import annotations

import ast
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MAX_LINES = 60  # decorators and docstring included


def _tracked_python_files() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "*.py"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    return [REPO / line for line in out.split()]


def function_lengths(paths: list[Path], root: Path = REPO) -> list[tuple[str, int]]:
    """('file:line name', lines) of every function and method in `paths`."""
    found = []
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                start = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                found.append((f"{path.relative_to(root)}:{node.lineno} {node.name}", node.end_lineno - start + 1))
    return found


def test_the_scan_sees_every_package_and_the_tests():
    names = {name.split()[-1] for name, _ in function_lengths(_tracked_python_files())}
    assert {"ingest_file", "make_runner", "make_env", "render_episode_png", "write_recording", "main"} <= names


def test_the_scan_counts_decorators_and_body(tmp_path: Path):
    body = "\n".join(f"    x{i} = {i}" for i in range(61))
    (tmp_path / "long.py").write_text(f"@staticmethod\ndef f():\n{body}\n")
    assert function_lengths([tmp_path / "long.py"], tmp_path) == [("long.py:2 f", 63)]


def test_no_function_is_over_60_lines():
    long = [f"{name} ({n} lines)" for name, n in function_lengths(_tracked_python_files()) if n > MAX_LINES]
    assert not long, f"functions over {MAX_LINES} lines: {', '.join(long)}"
