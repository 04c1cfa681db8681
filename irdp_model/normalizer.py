"""Min-max normalisation to [-1, 1], stored with the checkpoint as JSON.

Statistics are per dimension (shape (D,)) or, for a sequence such as the action chunk, per row
and dimension (shape (L, D)): then a prefix of length l < L uses the first l rows. A dimension
whose range is (nearly) zero is only centred when normalised (dividing by its range would blow
sensor noise up to full scale) and decodes to its constant: training never showed it anything
else (the relative pose at "now", a tool orientation that never changed).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

__all__ = ["Normalizer"]

_MIN_RANGE = 1e-4


class Normalizer:
    """Maps each named field (proprio, wrench, action) x -> x * scale + offset, per dimension (and row)."""

    def __init__(self, stats: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> None:
        self.stats = {k: (np.asarray(lo, np.float32), np.asarray(hi, np.float32)) for k, (lo, hi) in stats.items()}
        # per field: scale, offset, is-narrow mask, centre (each (D,) or (L, D))
        self._params: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        for name, (lo, hi) in self.stats.items():
            span = hi - lo
            wide = span > _MIN_RANGE
            centre = ((lo + hi) / 2.0).astype(np.float32)
            scale = np.where(wide, 2.0 / np.where(wide, span, 1.0), 1.0).astype(np.float32)
            offset = np.where(wide, -1.0 - lo * scale, -centre).astype(np.float32)
            self._params[name] = (scale, offset, ~wide, centre)

    def _get(self, name: str, like: torch.Tensor) -> list[torch.Tensor]:
        params = self._params[name]
        if params[0].ndim == 2:  # per row: the input is a chunk (..., l, D) or one of its prefixes
            params = tuple(p[: like.shape[-2]] for p in params)
        return [torch.as_tensor(p, device=like.device) for p in params]

    def normalize(self, name: str, x: torch.Tensor) -> torch.Tensor:
        scale, offset, _, _ = self._get(name, x)
        return x * scale + offset

    def unnormalize(self, name: str, x: torch.Tensor) -> torch.Tensor:
        scale, offset, narrow, centre = self._get(name, x)
        return torch.where(narrow, centre.to(x.dtype), (x - offset) / scale)

    def to_json(self) -> dict[str, Any]:
        return {k: {"min": lo.tolist(), "max": hi.tolist()} for k, (lo, hi) in self.stats.items()}

    @classmethod
    def load_checked(cls, path: Any, data: Any) -> Normalizer:
        """from_json for a file from disk: a broken one is a one-line CheckpointError naming it."""
        from irdp_data.errors import CheckpointError

        try:
            norm = cls.from_json(data)
        except (AttributeError, KeyError, TypeError, ValueError) as err:
            raise CheckpointError(f"{path}: broken normaliser ({type(err).__name__}: {err})") from None
        for name, (lo, hi) in norm.stats.items():
            if (
                lo.shape != hi.shape
                or lo.ndim not in (1, 2)
                or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)))
            ):
                raise CheckpointError(
                    f"{path}: broken normaliser ({name}: min/max of shapes {lo.shape}/{hi.shape}, or not finite)"
                )
        return norm

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Normalizer:
        return cls({k: (np.asarray(v["min"], np.float32), np.asarray(v["max"], np.float32)) for k, v in data.items()})
