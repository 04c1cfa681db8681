"""Errors of the simulator a user can hit (one line, printed by the CLI without a traceback)."""

from __future__ import annotations

from irdp_data.errors import ConfigError

__all__ = ["UnknownTaskError", "UnknownVariantError"]


class UnknownTaskError(ConfigError):
    """`--task` names no task."""


class UnknownVariantError(ConfigError):
    """`--variant` names no variant."""
