"""Diffusion math: squared-cosine schedule, training targets, deterministic DDIM (eta = 0).

Written here rather than taken from `diffusers` (not a dependency): a few lines give exact
control of the eta = 0 path that consistent inference (Alg. 1) relies on: the same initial
noise and conditioning always give the same chunk, bit for bit, and every operation is
per-element, so a prefix of the chunk is denoised exactly as inside the full chunk.

Parameterisations (k the diffusion step, abar its cumulative alpha, x0 the clean chunk):
    x_k = sqrt(abar) x0 + sqrt(1 - abar) eps
    eps-prediction: target eps;  sample-prediction: target x0;
    v-prediction (paper Eq. velocity): target v = sqrt(abar) eps - sqrt(1 - abar) x0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch

from irdp_data.errors import ConfigError

__all__ = ["DiffusionConfig", "NoiseSchedule", "ddim_sample"]


@dataclass
class DiffusionConfig:
    """Noise schedule and sampler settings."""

    prediction: Literal["v", "eps", "sample"] = "v"  # what the denoiser outputs; v per paper Sec. III-D
    train_steps: int = 100  # diffusion steps K at training (paper's public configuration)
    inference_steps: int = 8  # DDIM steps at inference; must divide train_steps
    clip_sample: bool = True  # clip the predicted clean chunk to the normalised range [-1, 1]

    def __post_init__(self) -> None:
        if self.train_steps < 1 or not 1 <= self.inference_steps <= self.train_steps:
            raise ConfigError(
                f"diffusion: expected 1 <= inference_steps <= train_steps, got {self.inference_steps}, {self.train_steps}"
            )


def _squared_cosine_alphas_cumprod(n_steps: int, max_beta: float = 0.999) -> torch.Tensor:
    """Nichol & Dhariwal's cosine schedule ("squaredcos_cap_v2"), betas capped at max_beta."""

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [min(1 - alpha_bar((i + 1) / n_steps) / alpha_bar(i / n_steps), max_beta) for i in range(n_steps)]
    return torch.cumprod(1.0 - torch.tensor(betas, dtype=torch.float64), dim=0)


class NoiseSchedule:
    def __init__(self, cfg: DiffusionConfig) -> None:
        self.cfg = cfg
        self.alphas_cumprod = _squared_cosine_alphas_cumprod(cfg.train_steps).float()
        self._ddim_coefs: dict[tuple[int, int], tuple[float, float, float, float]] = {}
        self._step_batches: dict[tuple[int, torch.device], list[torch.Tensor]] = {}

    def _coef(self, k: torch.Tensor, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        abar = self.alphas_cumprod.to(like.device)[k].view(-1, *([1] * (like.dim() - 1)))
        return abar.sqrt(), (1.0 - abar).sqrt()

    def add_noise(self, x0: torch.Tensor, eps: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        a, s = self._coef(k, x0)
        return a * x0 + s * eps

    def target(self, x0: torch.Tensor, eps: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """What the denoiser is trained to output at step k."""
        if self.cfg.prediction == "eps":
            return eps
        if self.cfg.prediction == "sample":
            return x0
        a, s = self._coef(k, x0)
        return a * eps - s * x0

    def timesteps(self) -> list[int]:
        """DDIM steps, high to low, evenly spaced ("leading" spacing)."""
        ratio = self.cfg.train_steps // self.cfg.inference_steps
        return [i * ratio for i in reversed(range(self.cfg.inference_steps))]

    def step_batches(self, batch: int, device: torch.device) -> list[torch.Tensor]:
        """The DDIM steps as (batch,) long tensors, made once per (batch, device) and kept (read only)."""
        key = (batch, device)
        if key not in self._step_batches:
            with torch.inference_mode(False):  # ordinary tensors, whatever mode the first call ran in
                self._step_batches[key] = [
                    torch.full((batch,), k, dtype=torch.long, device=device) for k in self.timesteps()
                ]
        return self._step_batches[key]

    def ddim_step(self, out: torch.Tensor, k: int, k_prev: int, x: torch.Tensor) -> torch.Tensor:
        """One eta = 0 DDIM step from step k to k_prev (k_prev < 0 means the clean sample); the
        only implementation (the streaming runner calls it too, on a few rows: its scalars are
        computed once per (k, k_prev) and kept, as a step is a handful of tiny tensor ops)."""
        coefs = self._ddim_coefs.get((k, k_prev))
        if coefs is None:
            abar = self.alphas_cumprod[k].item()
            abar_prev = self.alphas_cumprod[k_prev].item() if k_prev >= 0 else 1.0
            coefs = self._ddim_coefs[(k, k_prev)] = (
                math.sqrt(abar),
                math.sqrt(1.0 - abar),
                math.sqrt(abar_prev),
                math.sqrt(1.0 - abar_prev),
            )
        a, s, a_prev, s_prev = coefs
        if self.cfg.prediction == "eps":
            x0, eps = (x - s * out) / a, out
        elif self.cfg.prediction == "sample":
            x0, eps = out, (x - a * out) / s
        else:
            x0, eps = a * x - s * out, a * out + s * x
        if self.cfg.clip_sample:
            x0 = x0.clamp(-1.0, 1.0)
        return a_prev * x0 + s_prev * eps


def ddim_sample(
    denoise: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], noise: torch.Tensor, schedule: NoiseSchedule
) -> torch.Tensor:
    """Run DDIM from `noise` (B, L, A); `denoise(x, k_b)` returns the model output for batch steps k_b."""
    x = noise
    ratio = schedule.cfg.train_steps // schedule.cfg.inference_steps
    for k, k_b in zip(schedule.timesteps(), schedule.step_batches(x.shape[0], x.device)):
        x = schedule.ddim_step(denoise(x, k_b), k, k - ratio, x)
    return x
