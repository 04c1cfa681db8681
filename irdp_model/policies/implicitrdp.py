"""ImplicitRDP and the diffusion policies that share its network: the ablation variants and the DP baseline.

One network class (`irdp_model.model.ImplicitRDP`) diffuses the action chunk itself; `ModelConfig`
picks the denoiser (the causal transformer, or the DP baseline's U-Net) and how the force enters
(fast SSL tokens, slow tokens, or not at all). Closed loop: a model with SSL (fast force tokens)
runs consistent inference (`ConsistentRunner`, paper Alg. 1), the others a receding horizon.
"""

from __future__ import annotations

import numpy as np
import torch

from irdp_model.chunk import ActionChunk, chunk_wrench_rows
from irdp_model.config import RunConfig
from irdp_model.fast_path import convert_policy
from irdp_model.inference_config import InferenceConfig
from irdp_model.model import ImplicitRDP
from irdp_model.policies.base import Policy
from irdp_model.runners import ConsistentRunner, RecedingHorizonRunner, Runner
from irdp_model.windows import action_dim, network_shape

__all__ = ["ImplicitRDPPolicy"]


class ImplicitRDPPolicy(Policy):
    """Diffusion on the (augmented) action chunk: ImplicitRDP, its variants and the DP baseline."""

    architecture = "implicitrdp"

    @classmethod
    def build_model(cls, cfg: RunConfig) -> ImplicitRDP:
        return ImplicitRDP(cfg.model, **network_shape(cfg.window))

    @torch.no_grad()
    def encode_fast(self, wrench: np.ndarray) -> torch.Tensor | None:
        """Raw wrench rows (L, 6) from chunk row 0 (step t - h_o + 1) onward -> fast tokens (1, L, D); None without SSL."""
        if not self.model.uses_fast:
            return None
        return self.model.encode_fast(self.normalizer.normalize("wrench", self._tensor(wrench)[None]))

    def initial_noise(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """A^K for one chunk, (1, horizon, A)."""
        w = self.config.window
        return torch.randn((1, w.horizon, action_dim(w)), generator=generator).to(self.device)

    def predict_chunk(self, obs: dict[str, np.ndarray], generator: torch.Generator | None = None) -> ActionChunk:
        """One-shot chunk (see `Policy.predict_chunk`; the DP baseline, variants without SSL). An SSL
        model's fast rows also take the `fast_lag_steps` rows before them, the first row repeated
        when there are fewer; its future wrench is unknown, so the last observed wrench is held for
        the rest of the chunk (the closed-loop runner streams the real one instead)."""
        w = self.config.window
        h_o = w.n_obs_steps
        pos, quat = np.asarray(obs["tcp_pos"])[-h_o:], np.asarray(obs["tcp_quat"])[-h_o:]
        wrench = np.asarray(obs["wrench"], np.float64)[-h_o:] if "wrench" in obs else None
        slow = self.encode_slow(obs.get("images"), pos, quat, wrench)
        fast = None
        if self.model.uses_fast:
            if wrench is None:
                raise ValueError("predict_chunk: this SSL policy needs obs['wrench'] (>= h_o, 6)")
            observed = np.asarray(obs["wrench"], np.float64)
            fast = self.encode_fast(chunk_wrench_rows(observed, len(observed) - 1, h_o, w.horizon, w.fast_lag_steps))
        chunk = self.sample(slow, fast, self.initial_noise(generator))
        return self.decode(chunk, pos[-1], quat[-1])

    def make_runner(self, cfg: InferenceConfig) -> Runner:
        """ConsistentRunner for SSL models (mode auto / closed_loop), RecedingHorizonRunner otherwise;
        on a copy with packed denoiser weights when `cfg.fast_path` asks for one."""
        policy = convert_policy(self, cfg.fast_path)  # a copy with packed denoiser weights, or the policy itself
        closed = cfg.mode == "closed_loop" or (cfg.mode == "auto" and self.model.uses_fast)
        return ConsistentRunner(policy, cfg) if closed else RecedingHorizonRunner(policy, cfg)
