"""The named training presets (`irdp-train --preset NAME`): one YAML file per preset in this folder.

The files are the only copy of the presets (shipped as package data, pyproject.toml), read by
`irdp_model.config.resolve_config` and listed by `irdp-train --help`. This module loads no torch.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from irdp_data.config import read_config_file
from irdp_data.errors import ConfigError

__all__ = ["PRESET_DIR", "preset_names", "read_preset"]

PRESET_DIR = Path(__file__).resolve().parent


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def read_preset(name: str) -> dict[str, Any]:
    """The preset's values over the dataclass defaults (nested sections)."""
    if name not in preset_names():
        raise ConfigError(f"--preset: expected one of {preset_names()}, got {name!r}")
    return read_config_file(PRESET_DIR / f"{name}.yaml")
