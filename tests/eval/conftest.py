"""tests/eval: a saved tiny checkpoint; helpers live in tiny_policies.py (imported by path, like tests/model)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from tiny_policies import tiny_policy  # noqa: E402


@pytest.fixture()
def tiny_checkpoint(tmp_path: Path) -> Path:
    """A saved SSL checkpoint folder (config.json, normalizer.json, model.safetensors)."""
    path = tmp_path / "ckpt"
    path.mkdir()
    tiny_policy("implicitrdp").save(path)
    return path
