"""How a policy is executed in closed loop (`InferenceConfig`), without torch.

Its own module so the tools that take these settings as flags (irdp-eval, irdp-serve) build their
`--help` from this one dataclass without loading torch; the runners are in irdp_model/runners.py (and irdp_model/rdp_runner.py).
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field
from typing import Literal

from irdp_data.errors import ConfigError

__all__ = ["InferenceConfig", "LoopMode", "FastPath", "FAST_PATHS"]

LoopMode = Literal["auto", "closed_loop", "receding"]
FastPath = Literal["none", "int8", "fp16", "int4"]  # irdp_model/fast_path.py converts the denoiser to the last three
FAST_PATHS: tuple[str, ...] = typing.get_args(FastPath)


@dataclass
class InferenceConfig:
    """How a policy is executed in closed loop."""

    mode: LoopMode = "auto"  # auto: consistent inference (Alg. 1) for SSL models, RDP's slow-fast loop for RDP, receding horizon otherwise
    exec_horizon: int = 6  # h_e: control steps per chunk before the slow loop refreshes (paper: 0.6 s at 10 Hz)
    latency_steps: int = field(
        default=1, metadata={"flag": "--latency"}
    )  # l: executed row = h_o - 1 + i + l (1: the target for the next control instant)
    seed: int = 0  # seeds the initial-noise generator at every reset (same seed, same rollout)
    record_attention: bool = False  # keep first-layer attention to visual vs force tokens per step
    incremental: bool = (
        True  # run the denoiser only on prefix rows whose inputs changed (transformer; irdp_model/runners.py)
    )
    fast_path: FastPath = field(
        default="none",
        metadata={
            "help": "denoiser linear layers for inference: int8 (1/4 the weight bytes), fp16 (1/2) or int4 (1/8, "
            "AVX2 + a C compiler), CPU only, on a converted copy (irdp_model/fast_path.py); none: fp32. "
            "Trade-off measured in docs/evaluation.md"
        },
    )

    def __post_init__(self) -> None:
        if self.mode not in typing.get_args(LoopMode):
            raise ConfigError(f"inference.mode: expected auto, closed_loop or receding, got {self.mode!r}")
        if self.exec_horizon < 1:
            raise ConfigError(f"inference.exec_horizon: expected >= 1, got {self.exec_horizon}")
        if self.latency_steps < 0:
            raise ConfigError(f"inference.latency_steps: expected >= 0, got {self.latency_steps}")
        if self.fast_path not in FAST_PATHS:
            raise ConfigError(f"inference.fast_path: expected one of {', '.join(FAST_PATHS)}, got {self.fast_path!r}")

    def check(self, horizon: int, n_obs_steps: int) -> None:
        """The last row used, h_o - 1 + (h_e - 1) + l, must lie inside the chunk."""
        last = n_obs_steps + self.exec_horizon - 2 + self.latency_steps
        if last >= horizon:
            raise ConfigError(
                f"inference: expected h_o + h_e + l - 1 <= horizon {horizon}, got h_o={n_obs_steps}, "
                f"h_e={self.exec_horizon}, l={self.latency_steps}"
            )
