"""Per-dimension min-max normalisation to [-1, 1], stored with the checkpoint as JSON.

A dimension whose range is (nearly) zero is only centred: dividing by its range would blow
sensor noise up to full scale.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

__all__ = ["Normalizer"]

_MIN_RANGE = 1e-4


class Normalizer:
    """Maps each named field (proprio, wrench, action) x -> x * scale + offset, last axis per dimension."""

    def __init__(self, stats: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
        self.stats = {k: (np.asarray(lo, np.float32), np.asarray(hi, np.float32)) for k, (lo, hi) in stats.items()}
        self._params: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for name, (lo, hi) in self.stats.items():
            span = hi - lo
            wide = span > _MIN_RANGE
            scale = np.where(wide, 2.0 / np.where(wide, span, 1.0), 1.0).astype(np.float32)
            offset = np.where(wide, -1.0 - lo * scale, -(lo + hi) / 2.0).astype(np.float32)
            self._params[name] = (scale, offset)

    def _get(self, name: str, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        scale, offset = self._params[name]
        return torch.as_tensor(scale, device=like.device), torch.as_tensor(offset, device=like.device)

    def normalize(self, name: str, x: torch.Tensor) -> torch.Tensor:
        scale, offset = self._get(name, x)
        return x * scale + offset

    def unnormalize(self, name: str, x: torch.Tensor) -> torch.Tensor:
        scale, offset = self._get(name, x)
        return (x - offset) / scale

    def to_json(self) -> dict[str, Any]:
        return {k: {"min": lo.tolist(), "max": hi.tolist()} for k, (lo, hi) in self.stats.items()}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> "Normalizer":
        return cls({k: (np.asarray(v["min"], np.float32), np.asarray(v["max"], np.float32)) for k, v in data.items()})
