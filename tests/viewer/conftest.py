"""Shared fixtures of the viewer tests (helpers live in viewer_data.py)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from viewer_data import helix_episode, write_dataset

os.environ.setdefault("MUJOCO_GL", "egl")  # a simulator recording is made headless in test_recording_view


@pytest.fixture(scope="session")
def helix_dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[dict[str, np.ndarray]]]:
    """Two episodes (40 and 60 steps) with 24x32 images; built once for the module's tests."""
    episodes = [helix_episode(40, seed=1), helix_episode(60, seed=2)]
    path = write_dataset(tmp_path_factory.mktemp("viewer") / "helix.zarr", episodes)
    return path, episodes
