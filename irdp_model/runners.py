"""The runners: closed-loop execution of a policy at 10 Hz, consistent inference (paper Alg. 1) and receding horizon.

    runner = policy.make_runner(InferenceConfig(exec_horizon=6, latency_steps=1, seed=0))   # or inference.make_runner
    runner.reset()
    for each control step:
        target = runner.act(ObsRow(image, tcp_pos_m, tcp_quat_xyzw, wrench))   # -> Target
        send target.pos_m, target.quat_xyzw to the robot (reached by the next step)

`ObsRow` is one 10 Hz row in the dataset's conventions (the image as stored by the ingest, the
wrench of `window.wrench_key`); the runner keeps the history itself.

Chunk indexing (irdp_model/chunk.py): row j of a chunk started at step t is the target for step
t - h_o + 1 + j, so at fast step i (step t + i) the runner executes row h_o - 1 + i + l, i.e. the
last row of a prefix of length h_o + i + l, exactly as Alg. 1. Latency l >= 1 points at the next
control instant (l = 0 re-commands the current pose at each chunk start).

ConsistentRunner (SSL models), per chunk: encode the slow observation once (`encode_slow` also
computes the slow tokens' cross-attention keys/values, cached in `SlowContext`), draw A^K from
the runner's seeded generator, cache both. Per step: encode the wrench rows of the chunk so far
(row j pairs with the wrench of step j - `window.fast_lag_steps`; rows not observed yet, the
last l - lag, hold the newest sample: a causal GRU lets only those tokens see the fill),
denoise the prefix of A^K of length h_o + i + l with DDIM eta = 0, execute its last row.
Because DDIM eta = 0 is deterministic and the denoiser is causal, step i's prefix equals the
first rows of a one-shot denoise of the full chunk with the same wrench (tested).
The slow loop refreshes every h_e steps (paper: 0.6 s = 6 steps).

What a fast step costs (`InferenceConfig.incremental`, on by default for the transformer): the
denoiser is causal, so at every DDIM step the rows of the prefix whose inputs did not change since
the previous fast step (same noise, same wrench rows) have the same activations in every layer.
`_ChunkState` finds the first changed row and runs the model's own incremental mode from there:
`encode_fast(rows, state=...)` continues the GRU from the token of the last unchanged row (a
GRU's output is its hidden state), and `ddim_sample` (the one DDIM loop) calls `model.denoise`
with the chunk's `DenoiserCache` (irdp_model/model.py: the self-attention K/V per DDIM step and
layer, the cross-attention memory of every DDIM step with the time and slow tokens' K/V computed
once per chunk and the new fast tokens' once per fast step) on the changed rows only (l - lag + 1
per step, one with the defaults, instead of the padded horizon). The result equals the
full-prefix `model.denoise` (and the one-shot GRU) to float rounding (the matmul shapes differ,
so not bit for bit; tested to 1e-5).

The fast path (`InferenceConfig.fast_path`, `irdp-eval --fast-path`): `ImplicitRDPPolicy.make_runner` gives the
runner a copy of the policy whose denoiser's linear layers are int8, fp16 or int4 (irdp_model/fast_path.py;
measured trade-off in docs/evaluation.md); int4 also runs each decoder layer of the incremental step as
one C call (`DecoderBlock.fused`). Off by default.

RecedingHorizonRunner (DP baseline, variants without SSL; any model with mode="receding"):
one chunk per refresh from the same slow observation schedule, then rows h_o - 1 + l .. of it
executed open loop for h_e steps.

Asynchronous chunk generation (`Runner.set_refresh_delay(d, early)`, every runner; irdp-eval
--latency-ms): a refresh due at step t starts from step t's slow observation (and draws its noise
then, in the same order as without a delay), but the chunk in service keeps being executed for d
more steps, at fast steps h_e .. h_e + d - 1; step t + d switches to the new chunk at fast step d.
With `early`, step t + d - 1 also computes the new chunk's fast step d - 1 into `runner.early`,
for a command that switches inside that period. `act` returns None until the first chunk is
ready. The chunk must hold the rows served: h_o + h_e + d + l - 1 <= horizon, and d <= h_e (one
refresh at a time); `max_refresh_delay()` is the largest d. d = 0 (the default) is the loop above.

`record_attention=True` keeps, for every fast step, the first layer's cross-attention summed
over the visual and over the force tokens (averaged over heads, queries of the prefix and DDIM
steps): the paper's attention figure (`Runner.attention`). The weights come from the denoiser's
own forward (`denoise(..., record=)`) on the whole prefix, so recording runs the full-prefix
path rather than the incremental one.

A runner takes any `irdp_model.policies.Policy` (which one a method uses is its `make_runner`);
RDP's runner is irdp_model/rdp_runner.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from irdp_data.errors import ConfigError
from irdp_model.chunk import ActionChunk, chunk_wrench_rows
from irdp_model.diffusion import ddim_sample
from irdp_model.inference_config import InferenceConfig
from irdp_model.model import CausalTransformerDenoiser, SlowContext

__all__ = ["ObsRow", "Target", "AttentionShare", "Runner", "ConsistentRunner", "RecedingHorizonRunner"]


@dataclass
class ObsRow:
    """One 10 Hz observation in the dataset's conventions."""

    image: np.ndarray | None  # (H, W, 3) uint8 RGB as the dataset stores it (None for a model without images)
    tcp_pos_m: np.ndarray  # (3,) world TCP position
    tcp_quat_xyzw: np.ndarray  # (4,) world from TCP
    wrench: np.ndarray  # (6,) the policy's wrench (window.wrench_key), N and N m


@dataclass
class Target:
    """What to command now, and where it came from."""

    pos_m: np.ndarray  # (3,) world TCP target
    quat_xyzw: np.ndarray  # (4,)
    chunk_row: int  # row of the chunk that was executed
    fast_step: int  # i: control steps since the chunk started
    refreshed: bool  # True when this step started a new chunk (slow loop ran)
    chunk: ActionChunk  # the decoded prefix (closed loop) or the whole chunk (receding)


@dataclass
class AttentionShare:
    """First-layer cross-attention of one control step (averaged over heads, queries, DDIM steps)."""

    visual: float  # summed weight on the image tokens
    force: float  # summed weight on force tokens (fast tokens, or slow force tokens without SSL)
    other: float  # time and proprioception tokens


class _ChunkState:
    """The incremental fast steps of one chunk (see the module docstring): the denoiser's
    `DenoiserCache`, the raw wrench rows and fast tokens of the last step, and the denoised rows.
    Works out which rows changed since the last step and calls the model's own incremental
    mode on those: `encode_fast` continuing the GRU, `ddim_sample` over `denoise` with the cache."""

    def __init__(self, policy: Any, slow: SlowContext) -> None:
        self.policy, self.slow = policy, slow
        with torch.inference_mode():
            self.cache = policy.model.new_cache(slow, policy.schedule.timesteps())
        self.wrench: np.ndarray | None = None  # (n, 6) raw wrench rows of the last step ...
        self.fast: torch.Tensor | None = None  # ... and their fast tokens (1, n, D)
        self.done: torch.Tensor | None = None  # (1, n, A) the denoised prefix of the last step
        self.gru_rows = 0  # wrench rows the last step ran the GRU on
        self.last_rows = 0  # prefix rows the last step ran the denoiser on (l - lag + 1 after the first step)

    def _first_changed(self, wrench: np.ndarray) -> int:
        """The first row whose raw wrench differs from the last step's (rows past the last step count as changed)."""
        if self.wrench is None:
            return 0
        n = min(len(self.wrench), len(wrench))
        diff = np.flatnonzero((self.wrench[:n] != wrench[:n]).any(axis=1))
        return int(diff[0]) if diff.size else n

    def step(self, wrench: np.ndarray, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Wrench rows (L, 6) and the chunk's noise prefix (1, L, A) -> (fast tokens (1, L, D), normalised prefix (1, L, A))."""
        policy, model, n = self.policy, self.policy.model, len(wrench)
        with torch.inference_mode():
            s0 = self._first_changed(wrench)
            if s0 == 0:  # the chunk's first step: the one-shot (padded) GRU
                fast = policy.encode_fast(wrench)
                self.gru_rows = policy.config.window.horizon
            elif s0 < n:  # a row's fast token depends on the wrench rows up to it only
                w_n = policy.normalizer.normalize(
                    "wrench", torch.as_tensor(np.asarray(wrench[s0:], np.float32), device=self.slow.tokens.device)[None]
                )
                fast = torch.cat([self.fast[:, :s0], model.encode_fast(w_n, state=self.fast[:, s0 - 1])], dim=1)
                self.gru_rows = n - s0
            else:
                fast, self.gru_rows = self.fast[:, :n], 0
            start = min(
                s0, 0 if self.done is None else self.done.shape[1]
            )  # rows before it: same noise, same fast tokens
            self.last_rows = n - start
            out = self.done[:, :n] if self.done is not None else None
            if n > start:
                fast_new, steps = fast[:, start:], iter(self.cache.steps)
                x = ddim_sample(
                    lambda z, k: model.denoise(z, k, self.slow, fast_new, next(steps), start),
                    noise[:, start:n],
                    policy.schedule,
                )
                out = x if start == 0 else torch.cat([self.done[:, :start], x], dim=1)
            self.wrench, self.fast, self.done = np.array(wrench, copy=True), fast, out
        return fast, out.clone()  # the prefix outside inference mode: an ordinary tensor for the caller


class Runner:
    """Shared bookkeeping: the observation history, the chunk schedule, the seeded noise."""

    loop = "receding"  # how the runner executes a chunk, as evaluations report it
    # what one chunk is, swapped as a whole while a delayed refresh computes (set_refresh_delay)
    _chunk_fields: tuple[str, ...] = ("chunk_start", "slow", "noise", "_cache")

    def __init__(self, policy: Any, cfg: InferenceConfig) -> None:
        w = policy.config.window
        self.refresh_delay_steps, self.early_switch = 0, False
        cfg.check(w.horizon, w.n_obs_steps)
        self.policy, self.cfg = policy, cfg
        self.h_o, self.horizon, self.lag = w.n_obs_steps, w.horizon, w.fast_lag_steps
        self.model = policy.model
        if cfg.record_attention and not self.model.attention_modules():
            raise ConfigError("inference.record_attention: this model has no attention layers (the U-Net baseline)")
        # attention figures need the weights of the full call, so recording turns the incremental path off
        self._incremental = (
            cfg.incremental and not cfg.record_attention and isinstance(self.model.denoiser, CausalTransformerDenoiser)
        )
        self._cache: _ChunkState | None = None
        self.reset()

    @property
    def incremental(self) -> bool:
        """Whether the fast steps run the cached incremental path (`_ChunkState`) rather than the
        full prefix: asked for, a causal transformer denoiser, and no attention being recorded."""
        return self._incremental

    @property
    def chunk_cache(self) -> _ChunkState | None:
        """The incremental path's state for the current chunk (None on the full-prefix path or
        before the first chunk): what the cached fast steps reuse, for inspection."""
        return self._cache

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (clears the history; reseeds the noise with `seed` or the config's)."""
        self.generator = torch.Generator().manual_seed(self.cfg.seed if seed is None else int(seed))
        self.images: list[np.ndarray | None] = []
        self.pos: list[np.ndarray] = []
        self.quat: list[np.ndarray] = []
        self.wrench: list[np.ndarray] = []
        self.step_index = -1
        self.chunk_start = -1
        self.slow: SlowContext | None = None
        self.noise: torch.Tensor | None = None
        self._cache = None
        self._pending: tuple | None = None  # a refresh still computing: its _chunk_fields
        self.early: Target | None = None  # the pending chunk's target of this step (set_refresh_delay early)
        self.attention: list[AttentionShare] = []

    # -- history ---------------------------------------------------------------------------
    def _push(self, obs: ObsRow) -> None:
        self.images.append(None if obs.image is None else np.asarray(obs.image))
        self.pos.append(np.asarray(obs.tcp_pos_m, np.float64).reshape(3))
        self.quat.append(np.asarray(obs.tcp_quat_xyzw, np.float64).reshape(4))
        self.wrench.append(np.asarray(obs.wrench, np.float64).reshape(6))
        self.step_index += 1

    def _obs_window(self, t: int) -> np.ndarray:
        """History indices of the h_o slow observations ending at step t (edge-padded at the start)."""
        return np.clip(np.arange(t - self.h_o + 1, t + 1), 0, None)

    def _encode_slow(self, t: int) -> SlowContext:
        idx = self._obs_window(t)
        images = np.stack([self.images[j] for j in idx]) if self.policy.config.window.use_images else None
        wrench = np.stack([self.wrench[j] for j in idx]) if self.model.slow_force_proj is not None else None
        return self.policy.encode_slow(
            images, np.stack([self.pos[j] for j in idx]), np.stack([self.quat[j] for j in idx]), wrench
        )

    def _refresh(self) -> None:
        """The slow loop: encode the newest slow observation, draw A^K, cache both."""
        self.chunk_start = self.step_index
        self.slow = self._encode_slow(self.chunk_start)
        self.noise = self.policy.initial_noise(self.generator)
        self._cache = _ChunkState(self.policy, self.slow) if self._incremental else None

    def _sample(self, fast: torch.Tensor | None, noise: torch.Tensor) -> torch.Tensor:
        if not self.cfg.record_attention:
            return self.policy.sample(self.slow, fast, noise)
        shares: list[np.ndarray] = []
        n_q = noise.shape[1]

        def denoise(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
            record: dict[int, torch.Tensor | None] = {0: None}  # the first layer's cross-attention
            out = self.model.denoise(x, k, self.slow, fast, record=record)
            shares.append(self._attention_split(record[0], n_q, fast is not None))
            return out

        with torch.no_grad():
            x = ddim_sample(denoise, noise, self.policy.schedule)
        visual, force, other = np.mean(shares, axis=0)
        self.attention.append(AttentionShare(float(visual), float(force), float(other)))
        return x

    def _attention_split(self, weights: torch.Tensor | None, n_q: int, has_fast: bool) -> np.ndarray:
        """(B, heads, Lq, Lk) weights -> [visual, force, other] sums over keys, mean over heads and prefix queries."""
        assert weights is not None
        w = weights[0, :, :n_q].mean(dim=(0, 1)).double().cpu().numpy()  # (Lk,): memory = [time, slow..., fast...]
        h_o = self.h_o
        use_images = self.policy.config.window.use_images
        n_slow = self.slow.tokens.shape[1]
        slow = w[1 : 1 + n_slow]
        visual = slow[:h_o].sum() if use_images else 0.0
        force = w[1 + n_slow :].sum() if has_fast else 0.0
        if self.model.slow_force_proj is not None:
            force += slow[-h_o:].sum()  # slow token order: [images, proprio, force]
        return np.array([visual, force, w.sum() - visual - force])

    def _target(self, chunk: ActionChunk, row: int, i: int) -> Target:
        return Target(chunk.pos_m[row].copy(), chunk.quat_xyzw[row].copy(), row, i, i == 0, chunk)

    def _target_at(self, i: int) -> Target:
        """The current chunk's target at fast step i (control step chunk_start + i)."""
        raise NotImplementedError

    def act(self, obs: ObsRow) -> Target | None:
        """The target of this control step (None only with a refresh delay, before the first chunk is ready)."""
        self._push(obs)
        if self.refresh_delay_steps:
            return self._act_delayed()
        if self.chunk_start < 0 or self.step_index - self.chunk_start >= self.cfg.exec_horizon:
            self._refresh()
        return self._target_at(self.step_index - self.chunk_start)

    # -- asynchronous chunk generation -----------------------------------------------------
    def max_refresh_delay(self) -> int:
        """The most control steps a refresh may compute while the current chunk is served: that chunk's
        rows up to fast step h_e + d - 1 must exist (h_o + h_e + d + l - 1 <= horizon), and one refresh
        at a time (d <= h_e)."""
        h_e, lat = self.cfg.exec_horizon, self.cfg.latency_steps
        return max(0, min(h_e, self.horizon - self.h_o - h_e - lat + 1))

    def set_refresh_delay(self, steps: int, early: bool = False) -> None:
        """A refresh started at step t (from t's slow observation) becomes usable `steps` control steps
        later: steps t .. t + d - 1 keep fast-stepping the current chunk (fast steps h_e .., the newest
        wrench), step t + d switches to the new chunk at fast step d. `early`: at step t + d - 1 also
        compute the new chunk's fast step d - 1 into `self.early`, for a switch within that period."""
        if not 0 <= steps <= self.max_refresh_delay():
            raise ConfigError(
                f"refresh delay: expected 0 to {self.max_refresh_delay()} control steps "
                f"(h_o + h_e + d + l - 1 <= horizon {self.horizon}, d <= h_e {self.cfg.exec_horizon}), got {steps}"
            )
        self.refresh_delay_steps, self.early_switch = int(steps), bool(early)

    def _swap(self, fields: tuple | None) -> tuple:
        """The current chunk's fields, replaced by `fields` (None: left as they are)."""
        old = tuple(getattr(self, f) for f in self._chunk_fields)
        for name, value in zip(self._chunk_fields, fields or ()):
            setattr(self, name, value)
        return old

    def _act_delayed(self) -> Target | None:
        d, t = self.refresh_delay_steps, self.step_index
        if self._pending is not None and t - self._pending[0] >= d:  # the refresh is done: its chunk takes over
            self._swap(self._pending)
            self._pending = None
        newest = self.chunk_start if self._pending is None else self._pending[0]
        started = newest < 0 or t - newest >= self.cfg.exec_horizon
        if started:  # the slow loop starts on this step's observation; the current chunk stays in service
            current = self._swap(None)
            self._refresh()
            self._pending = self._swap(current)
        n_att = len(self.attention)
        target = self._target_at(t - self.chunk_start) if self.chunk_start >= 0 else None
        if target is not None:
            target.refreshed = started
        elif self.cfg.record_attention:  # one attention entry per control step, NaN before the first chunk
            self.attention.append(AttentionShare(math.nan, math.nan, math.nan))
        self.early = None
        if self.early_switch and self._pending is not None and t - self._pending[0] == d - 1:
            current = self._swap(self._pending)
            self.early = self._target_at(d - 1)
            self._pending = self._swap(current)
            del self.attention[n_att + 1 :]  # the entry of the target served, not of the early one
        return target


class ConsistentRunner(Runner):
    """Paper Alg. 1 (see the module docstring); needs a model with a fast (SSL) force encoder."""

    loop = "closed_loop"

    def __init__(self, policy: Any, cfg: InferenceConfig) -> None:
        if not policy.model.uses_fast:
            raise ConfigError(
                f"inference.mode: closed_loop needs a model with SSL (force_input 'fast'), got {policy.config.model.force_input!r}"
            )
        super().__init__(policy, cfg)

    def fast_step(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The cached-slow part of step i: (fast tokens, normalised prefix chunk) of length h_o + i + l."""
        length = self.h_o + i + self.cfg.latency_steps
        rows = chunk_wrench_rows(self.wrench, self.chunk_start, self.h_o, length, self.lag)
        if self._cache is not None:
            return self._cache.step(rows, self.noise[:, :length])
        fast = self.policy.encode_fast(rows)
        return fast, self._sample(fast, self.noise[:, :length])

    def _target_at(self, i: int) -> Target:
        _, chunk_n = self.fast_step(i)
        t = self.chunk_start
        chunk = self.policy.decode(chunk_n, self.pos[t], self.quat[t])
        return self._target(chunk, chunk_n.shape[1] - 1, i)


class RecedingHorizonRunner(Runner):
    """Open loop inside a chunk: one denoise per refresh, rows h_o - 1 + l + i executed for i < h_e."""

    _chunk_fields = (*Runner._chunk_fields, "_chunk")
    _chunk: ActionChunk | None = None  # the whole chunk of the current refresh

    def _refresh(self) -> None:
        super()._refresh()
        fast = None
        if self.model.uses_fast:  # an SSL model run open loop: the newest wrench held over the chunk
            fast = self.policy.encode_fast(
                chunk_wrench_rows(self.wrench, self.chunk_start, self.h_o, self.horizon, self.lag)
            )
        t = self.chunk_start
        self._chunk = self.policy.decode(self._sample(fast, self.noise), self.pos[t], self.quat[t])

    def _target_at(self, i: int) -> Target:
        return self._target(self._chunk, self.h_o - 1 + i + self.cfg.latency_steps, i)
