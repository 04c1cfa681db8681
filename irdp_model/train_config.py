"""Optimisation and bookkeeping of a training run (`RunConfig.train`), without torch.

Its own module so `irdp-train --help` writes its flags (`--max-steps`, `--seed`, ...) from these
fields without loading torch; the whole run's configuration is irdp_model/config.py.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from irdp_data.errors import ConfigError

__all__ = ["TrainConfig"]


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
    ckpt_every: int = 1000  # steps between kept checkpoints step_XXXXXXX/ (last/ follows each validation)
    log_every: int = 10  # steps between JSONL metric rows
    workers: int = 2  # data-loader worker processes (0: load in the main process)
    seed: int = 0  # seeds the split, data order, augmentation, noise and init
    device: str = "auto"  # "auto" (cuda if available), "cpu", "cuda" or "cuda:N"
    threads: int = 0  # torch intra-op threads on CPU; 0 leaves torch's default
    # Which episodes train (irdp_data/selection.py): all None/False = every episode of one task.
    episodes: str | None = field(default=None, metadata={"metavar": "LIST"})  # only these episodes, e.g. 0-9,12
    task: str | None = None  # only episodes with this task label (several: comma-separated; irdp-data info)
    success_only: bool = False  # only episodes labelled success=true
    any_task: bool = False  # allow several tasks in one unconditioned policy (refused otherwise)

    def __post_init__(self) -> None:
        for name in ("batch_size", "max_steps", "log_every", "val_batches"):
            if getattr(self, name) < 1:
                raise ConfigError(f"train.{name}: expected >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"train.ema_decay: expected 0 <= x < 1, got {self.ema_decay}")
        if not re.fullmatch(r"auto|cpu|cuda(:\d+)?", self.device):  # torch names more, which training cannot use
            raise ConfigError(f"train.device: expected auto, cpu, cuda or cuda:N, got {self.device!r}")
