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
from irdp_model.train_config import TrainConfig
from irdp_model.variants import VARIANTS
from irdp_model.windows import WindowConfig

__all__ = ["TrainConfig", "RunConfig", "VARIANTS", "resolve_config", "deep_merge"]


@dataclass
class RunConfig:
    """Everything a run needs; `policy.config` is this object."""

    window: WindowConfig = field(default_factory=WindowConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    variant: str = "implicitrdp"  # a name of VARIANTS: the label of logs, checkpoints and result tables
    architecture: Literal["implicitrdp", "rdp"] = "implicitrdp"  # rdp: tokenizer + latent diffusion (irdp_model/rdp.py)
    rdp: RDPConfig = field(default_factory=RDPConfig)  # the RDP tokenizer (used when architecture == "rdp")

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:  # a checkpoint of another label could not be loaded
            raise ConfigError(f"variant: expected one of {', '.join(VARIANTS)}, got {self.variant!r}")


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
            raise ConfigError(f"--variant: expected one of {', '.join(VARIANTS)}, got {variant!r}")
        data = deep_merge(data, {**VARIANTS[variant], "variant": variant})
    if path is not None:
        data = deep_merge(data, read_config_file(path))
    data = deep_merge(data, overrides or {})
    return load_config(RunConfig, None, data)
