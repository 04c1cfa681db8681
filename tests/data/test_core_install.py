"""`pip install .` with no extras is the data layer: it ingests, inspects, exports and imports a
recording with torch, MuJoCo and Rerun absent, and a command that needs an extra names it."""

from __future__ import annotations

import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest
from recording_factory import write_recording
from venvs import cached_venv

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow  # a venv (built once, cached) and a fresh install of the tree into it


def _core_python(tmp_path: Path) -> Path:
    """A venv with the core dependencies (cached) and this tree installed into it, built from a
    copy so that the build leaves nothing in the tree."""
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    python = cached_venv("irdp-core", ["setuptools>=77", *deps])
    src = tmp_path / "src"
    for name in ("irdp_data", "irdp_model", "pipelines", "viewer"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    install = [str(python), "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--force-reinstall"]
    subprocess.run([*install, str(src)], check=True, capture_output=True, timeout=300)
    return python


def _tool(python: Path, *argv: str, cwd: Path, tool: str = "irdp-data") -> subprocess.CompletedProcess:
    return subprocess.run([str(python.parent / tool), *argv], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_the_core_install_ingests_and_exports_without_torch_mujoco_or_rerun(tmp_path: Path) -> None:
    python = _core_python(tmp_path)
    absent = subprocess.run(
        [
            str(python),
            "-c",
            "import importlib.util as u; print([m for m in ('torch','mujoco','rerun') if u.find_spec(m)])",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        check=True,
    )
    assert absent.stdout.strip() == "[]"
    write_recording(tmp_path / "rec.mcap", duration_s=3.0)
    for argv in (
        ["inspect", "rec.mcap"],
        ["ingest", "rec.mcap", "--out", "ds.zarr", "--no-progress"],
        ["info", "ds.zarr"],
        ["export", "ds.zarr", "--format", "dp", "--out", "dp.zarr"],
        ["export", "ds.zarr", "--format", "lerobot", "--out", "lerobot_ds"],
        ["import-lerobot", "lerobot_ds", "--out", "back.zarr"],
    ):
        done = _tool(python, *argv, cwd=tmp_path)
        assert done.returncode == 0, f"irdp-data {' '.join(argv)}: {done.stderr}"
    viz = _tool(python, "viz", "ds.zarr", "--save", "x.rrd", cwd=tmp_path)
    assert viz.returncode == 2
    assert viz.stderr.strip().splitlines() == ["error: this command needs rerun: pip install 'irdp[viz]'"]
    assert "viz" in _tool(python, "--help", cwd=tmp_path).stdout
    for tool, argv, needs in (
        ("irdp-train", ["--data", "ds.zarr", "--out", "run"], "torch"),
        ("irdp-sim", ["tasks"], "mujoco"),
    ):
        done = _tool(python, *argv, cwd=tmp_path, tool=tool)
        extra = {"torch": "train", "mujoco": "sim"}[needs]
        assert (done.returncode, done.stderr.strip()) == (
            2,
            f"error: this command needs {needs}: pip install 'irdp[{extra}]'",
        )
