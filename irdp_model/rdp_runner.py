"""The RDP baseline's slow-fast loop at run time: `RDPRunner`, what `RDPPolicy.make_runner` returns.

    policy = Policy.load("runs/flip_rdp/last")          # an RDPPolicy (irdp_model/policies/rdp.py)
    runner = policy.make_runner(InferenceConfig())       # an RDPRunner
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
with the newest wrench held (RDP without its fast loop, for comparison). `set_refresh_delay`
(asynchronous chunk generation, irdp_model/runners.py) keeps decoding the current latent while
the next one is sampled.
"""

from __future__ import annotations

from typing import Any

import torch

from irdp_model.chunk import chunk_wrench_rows
from irdp_model.inference_config import InferenceConfig
from irdp_model.runners import Runner, Target

__all__ = ["RDPRunner"]


class RDPRunner(Runner):
    """RDP's slow-fast loop (see the module docstring)."""

    _chunk_fields = (*Runner._chunk_fields, "latent")

    def __init__(self, policy: Any, cfg: InferenceConfig) -> None:
        if not hasattr(policy, "decode_latent"):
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

    def _target_at(self, i: int) -> Target:
        chunk_n = self.fast_step(i)
        t = self.chunk_start
        return self._target(self.policy.decode(chunk_n, self.pos[t], self.quat[t]), chunk_n.shape[1] - 1, i)

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.latent = None
