"""Datasets for the export tests: simulator episodes recorded to MCAP and ingested, as a user would."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="session")
def sim_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two hole_insert episodes (61 and 51 steps at 10 Hz, 48x48 camera) through `irdp-data ingest`."""
    from irdp_data.cli import main
    from pipelines.sim.env import make_env
    from pipelines.sim.record import record_episode

    tmp = tmp_path_factory.mktemp("export")
    env = make_env("hole_insert", seed=0, image_size=(48, 48), camera_rate_hz=30)
    files = [str(record_episode(env, seed, tmp / f"ep{seed}.mcap").path) for seed in (1, 2)]
    out = tmp / "sim.zarr"
    assert main(["ingest", *files, "--out", str(out), "--no-progress"]) == 0
    return out
