"""The RDP baseline's network (Reactive Diffusion Policy, Xue et al., RSS 2025): tokenizer + latent diffusion.

RDP is the hierarchical slow-fast visual-force policy that ImplicitRDP replaces (paper Table I):

- Asymmetric Tokenizer (AT), stage 1: `encode` compresses a normalised action chunk (B, H, A)
  and the wrench rows that accompany it (B, H, 6) into a small latent (B, latent_steps,
  latent_dim), a VAE posterior (mean, log-variance); `decode` rebuilds the chunk's actions from
  the latent AND the wrench, causally in the wrench: action row j sees wrench rows <= j only, so
  at run time the chunk can be re-decoded at every control step with the newest reading.
- Latent Diffusion Policy (LDP), stage 2: the DP baseline's network (vision + proprioception
  slow tokens, the 1D conv U-Net, `ImplicitRDP` with denoiser "unet", no force input) trained to
  denoise the AT latent (normalised to [-1, 1] like actions) instead of the action chunk.

Row pairing is the dataset window's: action row j with the wrench row of step j -
`window.fast_lag_steps`, so a decoder row only uses a reading that exists when its target is sent.
`RDP` exposes the slow-loop calls of `ImplicitRDP` (`encode_slow`, `denoise`) so `Policy` and the
runners' bookkeeping work on it unchanged; the run-time side is irdp_model/rdp_runner.py, the
two-stage training irdp_model/rdp_train.py.

Choices (RDP's public code uses a conv VAE and a GRU-style causal decoder; this is a small version
sized for the CPU): the encoder is two temporal convolutions and an average pool to latent_steps
rows; the decoder projects the flattened latent to one vector z, runs a GRU over [z + position j,
wrench embedding j], and reads each row out from [GRU state j, z + position j]. The GRU sees the
wrench padded to the horizon and cut back (as `ForceGRU`): a prefix decode then equals the first
rows of the full-length one bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from irdp_data.errors import ConfigError
from irdp_model.model import Attention, ImplicitRDP, ModelConfig, SlowContext

__all__ = ["RDPConfig", "AsymmetricTokenizer", "RDP", "at_loss"]


@dataclass
class RDPConfig:
    """The tokenizer's shape and its training (stage 1); stage 2 uses `train` and `model` as DP does."""

    latent_steps: int = 4  # latent rows per chunk (window.horizon must be a multiple of it)
    latent_dim: int = 4  # channels per latent row (latent_steps x latent_dim numbers per chunk)
    hidden: int = 128  # width of the tokenizer's convolutions, GRU and read-out
    kl_weight: float = (
        1e-3  # weight of the KL term (mean over latent numbers) against the MSE (mean over action numbers)
    )
    at_steps: int = 2000  # optimiser steps of stage 1 (the tokenizer)
    at_batch_size: int = 64  # windows per tokenizer step (low-dimensional only: cheap)
    at_lr: float = 1e-3  # AdamW learning rate of the tokenizer

    def __post_init__(self) -> None:
        for name in ("latent_steps", "latent_dim", "hidden", "at_steps", "at_batch_size"):
            if getattr(self, name) < 1:
                raise ConfigError(f"rdp.{name}: expected >= 1, got {getattr(self, name)}")
        if self.kl_weight < 0:
            raise ConfigError(f"rdp.kl_weight: expected >= 0, got {self.kl_weight}")


class AsymmetricTokenizer(nn.Module):
    """Encoder (actions + wrench -> latent posterior) and causal decoder (latent + wrench -> actions)."""

    def __init__(self, cfg: RDPConfig, action_dim: int, horizon: int) -> None:
        super().__init__()
        if horizon % cfg.latent_steps:
            raise ConfigError(
                f"rdp.latent_steps: expected a divisor of window.horizon {horizon}, got {cfg.latent_steps}"
            )
        h, self.horizon, self.latent_shape = cfg.hidden, horizon, (cfg.latent_steps, cfg.latent_dim)
        self.enc = nn.Sequential(
            nn.Conv1d(action_dim + 6, h, 5, padding=2), nn.Mish(), nn.Conv1d(h, h, 5, padding=2), nn.Mish()
        )
        self.enc_out = nn.Conv1d(h, 2 * cfg.latent_dim, 1)  # mean and log-variance per latent row
        self.z_in = nn.Linear(cfg.latent_steps * cfg.latent_dim, h)
        self.pos = nn.Parameter(torch.randn(1, horizon, h) * 0.02)
        self.force_in = nn.Linear(6, h)
        self.gru = nn.GRU(h, h, batch_first=True)
        self.head = nn.Sequential(nn.Linear(2 * h, h), nn.Mish(), nn.Linear(h, action_dim))

    def encode(self, action: torch.Tensor, wrench: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised action (B, H, A) and wrench (B, H, 6) -> posterior mean, log-variance (B, latent_steps, latent_dim)."""
        x = self.enc(torch.cat([action, wrench], dim=-1).transpose(1, 2))
        mean, logvar = self.enc_out(F.adaptive_avg_pool1d(x, self.latent_shape[0])).transpose(1, 2).chunk(2, dim=-1)
        return mean, logvar.clamp(-10.0, 10.0)

    def decode(self, latent: torch.Tensor, wrench: torch.Tensor) -> torch.Tensor:
        """Latent (B, latent_steps, latent_dim), normalised wrench rows (B, L, 6), L <= horizon ->
        normalised action rows (B, L, A); row j depends on wrench rows <= j only."""
        n = wrench.shape[1]
        if n > self.horizon:
            raise ValueError(f"decode: expected at most {self.horizon} wrench rows, got {n}")
        z = self.z_in(latent.flatten(1))[:, None] + self.pos  # (B, H, h)
        f = F.gelu(self.force_in(F.pad(wrench, (0, 0, 0, self.horizon - n))))
        g, _ = self.gru(z + f)
        return self.head(torch.cat([g, z], dim=-1))[:, :n]  # cut after the head (see the module docstring)


def at_loss(
    at: AsymmetricTokenizer, action: torch.Tensor, wrench: torch.Tensor, eps: torch.Tensor, kl_weight: float
) -> tuple[torch.Tensor, dict[str, float]]:
    """VAE objective on normalised chunks: reconstruction MSE + kl_weight * KL(q || N(0, I)); eps (B, latent_steps, latent_dim)."""
    mean, logvar = at.encode(action, wrench)
    recon = at.decode(mean + eps * (0.5 * logvar).exp(), wrench)
    mse = ((recon - action) ** 2).mean()
    kl = 0.5 * (mean**2 + logvar.exp() - 1.0 - logvar).mean()
    return mse + kl_weight * kl, {"at_mse": float(mse.detach()), "at_kl": float(kl.detach())}


class RDP(nn.Module):
    """AT + LDP behind the slow-loop calls of `ImplicitRDP` (`encode_slow`, `denoise` work on the latent)."""

    slow_force_proj = None  # the LDP's slow observation holds no force (images + proprioception)

    def __init__(
        self,
        rdp: RDPConfig,
        model: ModelConfig,
        *,
        action_dim: int,
        proprio_dim: int,
        horizon: int,
        n_obs_steps: int,
        use_images: bool = True,
        fast_lag_steps: int = 0,
    ) -> None:
        super().__init__()
        if model.denoiser != "unet" or model.force_input != "none":
            raise ConfigError(
                f"model: RDP's latent diffusion is the DP U-Net on slow observations (denoiser 'unet', force_input 'none'), "
                f"got {model.denoiser!r}, {model.force_input!r}"
            )
        self.horizon, self.n_obs_steps, self.fast_lag_steps = horizon, n_obs_steps, fast_lag_steps
        self.at = AsymmetricTokenizer(rdp, action_dim, horizon)
        self.ldp = ImplicitRDP(
            model,
            action_dim=rdp.latent_dim,
            proprio_dim=proprio_dim,
            horizon=rdp.latent_steps,
            n_obs_steps=n_obs_steps,
            use_images=use_images,
        )

    @property
    def uses_fast(self) -> bool:
        return True  # the wrench enters every fast step, through the tokenizer's decoder

    @property
    def denoiser(self) -> nn.Module:
        return self.ldp.denoiser

    @property
    def vision(self) -> nn.Module | None:
        return self.ldp.vision

    def encode_slow(
        self, images: torch.Tensor | None, proprio: torch.Tensor, wrench: torch.Tensor | None = None
    ) -> SlowContext:
        return self.ldp.encode_slow(images, proprio)

    def denoise(self, noisy: torch.Tensor, k: torch.Tensor, slow: SlowContext, fast: Any = None) -> torch.Tensor:
        """(B, latent_steps, latent_dim) noisy normalised latent -> the LDP's output (eps / v / x0)."""
        return self.ldp.denoise(noisy, k, slow, None)

    def attention_modules(self) -> list[Attention]:
        return []  # the U-Net has no attention (no attention figure for RDP)
