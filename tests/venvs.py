"""Separate Python environments for reading our exports with other codebases' library versions
(zarr 2.18 as diffusion_policy pins it), created once under ~/.cache/irdp-test-venvs and reused."""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
from pathlib import Path

import pytest

CACHE = Path(os.environ.get("IRDP_TEST_VENVS", Path.home() / ".cache" / "irdp-test-venvs"))


def cached_venv(name: str, requirements: list[str]) -> Path:
    """The python of venv `name` with `requirements` installed; skips the test when they cannot
    be installed (no package registry reachable), saying so."""
    venv = CACHE / name
    python = venv / "bin" / "python"
    marker = venv / ".irdp-ready"
    want = "\n".join(requirements)
    CACHE.mkdir(parents=True, exist_ok=True)
    with open(CACHE / f".{name}.lock", "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # parallel test runs build it once
        if marker.is_file() and marker.read_text() == want and python.is_file():
            return python
        subprocess.run([sys.executable, "-m", "venv", "--clear", str(venv)], check=True, capture_output=True)
        install = [str(python), "-m", "pip", "install", "-q", *requirements]
        pip = subprocess.run(install, capture_output=True, text=True, timeout=600)
        if pip.returncode != 0:
            tail = " ".join(pip.stderr.split()[-40:])
            pytest.skip(f"cannot install {requirements} into {venv} (package registry unreachable?): {tail}")
        marker.write_text(want)
    return python


def run_in(python: Path, script: str, *args: str) -> str:
    """Run `script` with the venv's python (none of our code on its path); its stdout."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    res = subprocess.run([str(python), "-c", script, *args], capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    return res.stdout
