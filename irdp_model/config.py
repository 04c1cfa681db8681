"""The one configuration of a training run (window, model, diffusion, optimisation).

The dataclass defaults are the `default` preset; the other presets are YAML files of what differs
(irdp_model/presets/). Resolution order: preset -> config file (YAML/TOML) -> `--set section.key=value` flags -> the
dedicated flags (`--max-steps`, `--seed`, ...). Validated by `irdp_data.config.load_config`, and
saved resolved beside every checkpoint (`config.json`) and in the run folder (`config.yaml`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from irdp_data.config import deep_merge, load_config, read_config_file
from irdp_data.errors import ConfigError
from irdp_model.diffusion import DiffusionConfig
from irdp_model.model import ModelConfig
from irdp_model.presets import read_preset
from irdp_model.rdp import RDPConfig
from irdp_model.windows import WindowConfig

__all__ = ["TrainConfig", "RunConfig", "VARIANTS", "resolve_config", "deep_merge"]


@dataclass
class TrainConfig:
    """Optimisation and bookkeeping."""

    batch_size: int = 32  # global batch (split evenly across DDP ranks)
    lr: float = 3e-4  # AdamW learning rate of everything but the vision encoder
    vision_lr_scale: float = 0.1  # the vision encoder trains at lr * this (diffusion_policy's practice)
    weight_decay: float = 1e-3  # AdamW weight decay
    warmup_steps: int = 200  # linear warm-up, then cosine decay to 0 at max_steps
    max_steps: int = 3000  # optimiser steps in the whole run
    ema_decay: float = 0.999  # EMA of the weights used for validation and inference
    grad_clip: float = 1.0  # max global gradient norm; 0 disables
    val_every: int = 500  # steps between validations (and periodic checkpoints); 0 disables
    val_batches: int = 4  # validation batches per validation
    ckpt_every: int = (
        1000  # steps between kept periodic checkpoints `step_XXXXXXX/` ("last/" is updated at each validation)
    )
    log_every: int = 10  # steps between JSONL metric rows
    workers: int = 2  # data-loader worker processes (0: load in the main process)
    seed: int = 0  # seeds the split, data order, augmentation, noise and init
    device: str = "auto"  # "auto" (cuda if available), "cpu", "cuda", "cuda:1", ...
    threads: int = 0  # torch intra-op threads on CPU; 0 leaves torch's default
    # Which episodes train (irdp_data/selection.py): all None/False = every episode of one task.
    episodes: str | None = None  # "0-9,12": dataset episode indices and inclusive ranges
    task: str | None = None  # only episodes with this task label (several: comma-separated)
    success_only: bool = False  # only episodes labelled success=true
    any_task: bool = False  # allow several tasks in one unconditioned policy (refused otherwise)

    def __post_init__(self) -> None:
        for name in ("batch_size", "max_steps", "log_every", "val_batches"):
            if getattr(self, name) < 1:
                raise ConfigError(f"train.{name}: expected >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"train.ema_decay: expected 0 <= x < 1, got {self.ema_decay}")


@dataclass
class RunConfig:
    """Everything a run needs; `policy.config` is this object."""

    window: WindowConfig = field(default_factory=WindowConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    variant: str = "implicitrdp"  # free-form label used in logs and result tables
    architecture: Literal["implicitrdp", "rdp"] = "implicitrdp"  # rdp: tokenizer + latent diffusion (irdp_model/rdp.py)
    rdp: RDPConfig = field(default_factory=RDPConfig)  # the RDP tokenizer (used when architecture == "rdp")


# Variants of the paper's tables, as overrides on top of a preset (`--variant NAME`).
VARIANTS: dict[str, dict[str, Any]] = {
    "implicitrdp": {},
    "no_ssl": {"model": {"force_input": "slow"}},
    "no_ssl_no_vrr": {"model": {"force_input": "slow"}, "window": {"aux_target": "none"}},
    "aux_none": {"window": {"aux_target": "none"}},
    "aux_force": {"window": {"aux_target": "force"}},
    "eps": {"diffusion": {"prediction": "eps"}},
    "sample": {"diffusion": {"prediction": "sample"}},
    "rot6d": {"window": {"rotation": "6d"}},
    "absolute": {"window": {"relative_actions": False}},
    "dp": {
        "model": {"denoiser": "unet", "force_input": "none"},
        "window": {"aux_target": "none"},
        "diffusion": {"prediction": "eps"},
    },
    # RDP (Xue et al. 2025): an asymmetric tokenizer, then the DP network diffusing its latent (irdp_model/rdp.py)
    "rdp": {
        "architecture": "rdp",
        "model": {"denoiser": "unet", "force_input": "none"},
        "window": {"aux_target": "none"},
        "diffusion": {"prediction": "eps"},
    },
}


def resolve_config(
    preset: str = "default",
    path: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    variant: str | None = None,
) -> RunConfig:
    """Preset, then the variant's overrides, then the file, then `overrides` (nested dicts)."""
    data = read_preset(preset)
    if variant is not None:
        if variant not in VARIANTS:
            raise ConfigError(f"--variant: expected one of {sorted(VARIANTS)}, got {variant!r}")
        data = deep_merge(data, {**VARIANTS[variant], "variant": variant})
    if path is not None:
        data = deep_merge(data, read_config_file(path))
    data = deep_merge(data, overrides or {})
    return load_config(RunConfig, None, data)
