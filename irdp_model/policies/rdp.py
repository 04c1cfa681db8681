"""The RDP baseline's policy: diffusion on the tokenizer latent, decoded with the newest force.

    policy = Policy.load("runs/flip_rdp/last")          # an RDPPolicy (config architecture "rdp")
    runner = policy.make_runner(InferenceConfig())       # an RDPRunner (irdp_model/rdp_runner.py)

The network is irdp_model/rdp.py, the two-stage training irdp_model/rdp_train.py.
"""

from __future__ import annotations

import numpy as np
import torch

from irdp_data.errors import ConfigError
from irdp_model.chunk import ActionChunk, chunk_wrench_rows
from irdp_model.config import RunConfig
from irdp_model.inference_config import InferenceConfig
from irdp_model.model import SlowContext
from irdp_model.policies.base import Policy
from irdp_model.rdp import RDP
from irdp_model.rdp_runner import RDPRunner
from irdp_model.windows import network_shape

__all__ = ["RDPPolicy"]


class RDPPolicy(Policy):
    """`Policy` whose diffusion runs on the tokenizer latent; `decode_latent` turns it into action rows."""

    architecture = "rdp"

    @classmethod
    def build_model(cls, cfg: RunConfig) -> RDP:
        return RDP(cfg.rdp, cfg.model, **network_shape(cfg.window))

    @classmethod
    def fitted_stats(cls, cfg: RunConfig) -> dict[str, tuple[int, ...]]:
        """The tokenizer latent's min/max per latent row and channel (fitted after stage 1)."""
        return {"latent": (cfg.rdp.latent_steps, cfg.rdp.latent_dim)}

    def initial_noise(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """The latent's A^K, (1, latent_steps, latent_dim)."""
        r = self.config.rdp
        return torch.randn((1, r.latent_steps, r.latent_dim), generator=generator).to(self.device)

    @torch.no_grad()
    def sample_latent(self, slow: SlowContext, noise: torch.Tensor) -> torch.Tensor:
        """The slow loop: DDIM (eta = 0) on the latent -> the tokenizer's (unnormalised) latent (1, latent_steps, latent_dim)."""
        return self.normalizer.unnormalize("latent", self.sample(slow, None, noise))

    @torch.no_grad()
    def decode_latent(self, latent: torch.Tensor, wrench: np.ndarray) -> torch.Tensor:
        """The fast loop: latent (1, latent_steps, latent_dim) + raw wrench rows (L, 6) from chunk row 0 -> normalised chunk rows (1, L, A)."""
        return self.model.at.decode(latent, self.normalizer.normalize("wrench", self._tensor(wrench)[None]))

    def predict_chunk(self, obs: dict[str, np.ndarray], generator: torch.Generator | None = None) -> ActionChunk:
        """One-shot chunk (see `Policy.predict_chunk`): the newest wrench held for the rows not observed yet."""
        w = self.config.window
        h_o = w.n_obs_steps
        pos, quat = np.asarray(obs["tcp_pos"])[-h_o:], np.asarray(obs["tcp_quat"])[-h_o:]
        if "wrench" not in obs:
            raise ValueError("predict_chunk: the RDP policy decodes with the wrench: obs['wrench'] (>= h_o, 6)")
        observed = np.asarray(obs["wrench"], np.float64)
        latent = self.sample_latent(self.encode_slow(obs.get("images"), pos, quat), self.initial_noise(generator))
        rows = chunk_wrench_rows(list(observed), len(observed) - 1, h_o, w.horizon, w.fast_lag_steps)
        return self.decode(self.decode_latent(latent, rows), pos[-1], quat[-1])

    def make_runner(self, cfg: InferenceConfig) -> RDPRunner:
        """RDP's slow-fast loop (`mode="receding"`: decoded once per refresh with the newest wrench held)."""
        if cfg.fast_path != "none":
            raise ConfigError(
                f"fast_path: packs the transformer denoiser's weights; an RDP policy has none, got {cfg.fast_path!r}"
            )
        return RDPRunner(self, cfg)
