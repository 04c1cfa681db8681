"""ACP adaptive stiffness and virtual targets (paper Sec. III-C). Pure numpy, no I/O.

Sign convention (docs/ingest.md, "Physics"): the stored wrench is the one the environment applies to the TCP, so a
table under a tool pushing down gives +z. Then the virtual target lies inside the pushed surface:
    x_vt = x_tcp - f_world / k_adp
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from irdp_data.errors import ConfigError

__all__ = [
    "StiffnessParams",
    "adaptive_stiffness",
    "virtual_target",
    "stiffness_matrix",
]


@dataclass(frozen=True)
class StiffnessParams:
    """Adaptive-stiffness schedule; defaults are the paper's (Sec. IV-A)."""

    f_min_n: float = 0.5  # below this |f| the contact is treated as noise: k = k_max
    f_max_n: float = 5.0  # above this |f| the contact is firm: k = k_min
    k_min_n_per_m: float = 200.0
    k_max_n_per_m: float = 10000.0
    k_high_n_per_m: float = 10000.0  # orthogonal to the force direction (3x3 matrix only)

    def __post_init__(self) -> None:
        if not 0.0 <= self.f_min_n < self.f_max_n:
            raise ConfigError(f"stiffness: expected 0 <= f_min < f_max, got f_min={self.f_min_n}, f_max={self.f_max_n}")
        if not 0.0 < self.k_min_n_per_m <= self.k_max_n_per_m:
            raise ConfigError(
                f"stiffness: expected 0 < k_min <= k_max, got k_min={self.k_min_n_per_m}, k_max={self.k_max_n_per_m}"
            )


def adaptive_stiffness(force_world_n: np.ndarray, params: StiffnessParams = StiffnessParams()) -> np.ndarray:
    """k_adp [N/m] for each force row (..., 3): linear from k_max at f_min down to k_min at f_max."""
    f_norm = np.linalg.norm(np.asarray(force_world_n, dtype=np.float64), axis=-1)
    slope = (params.k_max_n_per_m - params.k_min_n_per_m) / (params.f_max_n - params.f_min_n)
    k = params.k_max_n_per_m - slope * (f_norm - params.f_min_n)
    return np.clip(k, params.k_min_n_per_m, params.k_max_n_per_m)


def virtual_target(tcp_pos_m: np.ndarray, force_world_n: np.ndarray, stiffness_n_per_m: np.ndarray) -> np.ndarray:
    """x_vt = x_tcp - f / k (..., 3); the minus makes the target lie inside the pushed surface."""
    k = np.asarray(stiffness_n_per_m, dtype=np.float64)[..., None]
    return np.asarray(tcp_pos_m, dtype=np.float64) - np.asarray(force_world_n, dtype=np.float64) / k


def stiffness_matrix(force_world_n: np.ndarray, params: StiffnessParams = StiffnessParams()) -> np.ndarray:
    """Full 3x3 stiffness (..., 3, 3): k_adp along the force direction, k_high orthogonal to it.

    K = k_high I + (k_adp - k_high) d d^T with d the unit force direction; with no force
    (|f| == 0) the direction is undefined and K = k_adp I (k_adp is k_max there anyway).
    """
    f = np.asarray(force_world_n, dtype=np.float64)
    k_adp = adaptive_stiffness(f, params)
    f_norm = np.linalg.norm(f, axis=-1, keepdims=True)
    d = np.divide(f, f_norm, out=np.zeros_like(f), where=f_norm > 0)
    eye = np.broadcast_to(np.eye(3), f.shape[:-1] + (3, 3))
    k_high = np.where(f_norm[..., 0] > 0, params.k_high_n_per_m, k_adp)[..., None, None]
    outer = d[..., :, None] * d[..., None, :]
    return k_high * eye + (k_adp[..., None, None] - k_high) * outer
