"""The RDP baseline at run time: `RDPPolicy` (latent sampling, tokenizer decoding) and its slow-fast loop.

    policy = Policy.load("runs/flip_rdp/last")          # an RDPPolicy (config architecture "rdp")
    runner = make_runner(policy, InferenceConfig())      # an RDPRunner
    target = runner.act(ObsRow(...))                     # as for every runner

RDPRunner, per chunk (the slow loop, every h_e steps): encode the slow observation, draw the
latent's initial noise from the runner's seeded generator, DDIM-sample the normalised latent with
the LDP, cache it. Per control step i (the fast loop, at the toolkit's 10 Hz grid; RDP's robot
runs its fast loop faster, the sim's control grid is 10 Hz): decode the cached latent with the
tokenizer over the wrench rows of the chunk so far and execute row h_o - 1 + i + l, the latency
handling of paper Alg. 1 as in ConsistentRunner: row j pairs with the wrench of step j -
`window.fast_lag_steps`, rows not observed yet hold the newest reading (`chunk_wrench_rows`), and
the decoder is causal, so step i's rows equal the first rows of a one-shot decode of the whole
chunk with the same wrench (tested). With `mode="receding"` the chunk is decoded once per refresh
with the newest wrench held (RDP without its fast loop, for comparison).
"""

from __future__ import annotations

import numpy as np
import torch

from irdp_model.inference import InferenceConfig, Runner, Target
from irdp_model.policy import ActionChunk, Policy, chunk_wrench_rows

__all__ = ["RDPPolicy", "RDPRunner"]


class RDPPolicy(Policy):
    """`Policy` whose diffusion runs on the tokenizer latent; `decode_latent` turns it into action rows."""

    def initial_noise(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """The latent's A^K, (1, latent_steps, latent_dim)."""
        r = self.config.rdp
        return torch.randn((1, r.latent_steps, r.latent_dim), generator=generator).to(self.device)

    @torch.no_grad()
    def sample_latent(self, slow, noise: torch.Tensor) -> torch.Tensor:  # type: ignore[no-untyped-def]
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


class RDPRunner(Runner):
    """RDP's slow-fast loop (see the module docstring)."""

    def __init__(self, policy: Policy, cfg: InferenceConfig) -> None:
        if not isinstance(policy, RDPPolicy):
            raise TypeError(
                f"RDPRunner: expected an RDPPolicy (Policy.load of an RDP checkpoint), got {type(policy).__name__}"
            )
        self.latent: torch.Tensor | None = None
        super().__init__(policy, cfg)

    @property
    def loop(self) -> str:  # type: ignore[override]
        return "receding" if self.cfg.mode == "receding" else "slow_fast"

    def _refresh(self) -> None:
        super()._refresh()  # slow observation and A^K of the latent
        self.latent = self.policy.sample_latent(self.slow, self.noise)  # type: ignore[attr-defined]

    def fast_step(self, i: int) -> torch.Tensor:
        """Normalised chunk rows (1, h_o + i + l, A): the cached latent decoded with the wrench observed so far."""
        length = self.h_o + i + self.cfg.latency_steps
        # receding: no fast loop, the wrench observed at the chunk's start held for all rows
        history = self.wrench[: self.chunk_start + 1] if self.cfg.mode == "receding" else self.wrench
        rows = chunk_wrench_rows(history, self.chunk_start, self.h_o, length, self.lag)
        return self.policy.decode_latent(self.latent, rows)  # type: ignore[attr-defined]

    def act(self, obs) -> Target:  # type: ignore[no-untyped-def]
        self._push(obs)
        if self.latent is None or self.step_index - self.chunk_start >= self.cfg.exec_horizon:
            self._refresh()
        i = self.step_index - self.chunk_start
        chunk_n = self.fast_step(i)
        t = self.chunk_start
        return self._target(self.policy.decode(chunk_n, self.pos[t], self.quat[t]), chunk_n.shape[1] - 1, i)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.latent = None
