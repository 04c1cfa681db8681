"""Shared fixtures: tiny configurations and small synthetic datasets written with DatasetWriter."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import write_synthetic_dataset  # noqa: E402

# Tiny models on a shared 2-core machine: one thread avoids OpenMP oversubscription stalls.
torch.set_num_threads(1)

TINY = {
    "window": {"image_hw": [24, 24], "crop_hw": [20, 20], "val_fraction": 0.25},
    "model": {
        "d_model": 32,
        "n_layers": 2,
        "n_heads": 4,
        "vision_width": 16,
        "dropout": 0.0,
        "unet_dims": [32, 64],
        "time_dim": 32,
    },
    "diffusion": {"inference_steps": 4},
    "train": {
        "batch_size": 8,
        "workers": 0,
        "warmup_steps": 2,
        "val_every": 0,
        "ckpt_every": 0,
        "log_every": 1,
        "val_batches": 1,
        "device": "cpu",
    },
}


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 episodes of ~40 steps, 24x24 images (read-only: tests must not write into it)."""
    return write_synthetic_dataset(
        tmp_path_factory.mktemp("data") / "tiny.zarr", n_episodes=4, n_steps=40, image_hw=(24, 24)
    )


@pytest.fixture()
def tiny_overrides() -> dict:
    import copy

    return copy.deepcopy(TINY)
