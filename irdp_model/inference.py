"""Closed-loop execution of a policy at 10 Hz: consistent inference (paper Alg. 1) and receding horizon.

    runner = make_runner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=0))
    runner.reset()
    for each control step:
        target = runner.act(ObsRow(image, tcp_pos_m, tcp_quat_xyzw, wrench))   # -> Target
        send target.pos_m, target.quat_xyzw to the robot (reached by the next step)

`ObsRow` is one 10 Hz row in the dataset's conventions (the image as stored by the ingest, the
wrench of `window.wrench_key`); the runner keeps the history itself.

Chunk indexing (irdp_model.policy): row j of a chunk started at step t is the target for step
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
the previous fast step (same noise, same fast tokens) have the same activations in every layer.
`_PrefixCache` keeps, per DDIM step and layer, their self-attention keys/values, per layer the
cross-attention memory of every DDIM step (time token per step; slow and fast tokens shared, as
they do not depend on the DDIM step, so the new fast tokens' keys/values are computed once per
fast step, not once per DDIM step), the DDIM coefficients of the fixed time steps and the
finished rows, and runs the layers only on the new rows (l - lag + 1 rows per step, one with
the defaults, instead of the padded horizon). Likewise the GRU continues from the cached hidden
state of the last settled row and runs on the changed wrench rows only. On those few rows a
step is ~1000 tiny ops, so it runs them as functional ops on the model's weights under
`torch.inference_mode` (no module call hooks, no autograd bookkeeping). The result equals the full-prefix `model.denoise` (and the
one-shot GRU) to float rounding (the matmul shapes differ, so not bit for bit; tested to 1e-5).

RecedingHorizonRunner (DP baseline, variants without SSL; any model with mode="receding"):
one chunk per refresh from the same slow observation schedule, then rows h_o - 1 + l .. of it
executed open loop for h_e steps.

`record_attention=True` keeps, for every fast step, the first layer's cross-attention summed
over the visual and over the force tokens (averaged over heads, queries of the prefix and DDIM
steps): the paper's attention figure (`Runner.attention`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F

from irdp_data.errors import ConfigError
from irdp_model.diffusion import DiffusionConfig, NoiseSchedule, ddim_sample
from irdp_model.model import CausalTransformerDenoiser, DecoderBlock, SlowContext, sinusoidal_embedding
from irdp_model.policy import ActionChunk, Policy, chunk_wrench_rows

__all__ = [
    "InferenceConfig",
    "ObsRow",
    "Target",
    "AttentionShare",
    "Runner",
    "ConsistentRunner",
    "RecedingHorizonRunner",
    "make_runner",
    "chunk_wrench_rows",
]


@dataclass
class InferenceConfig:
    """How a policy is executed in closed loop."""

    mode: Literal["auto", "closed_loop", "receding"] = "auto"  # auto: Alg. 1 for SSL models, receding horizon otherwise
    exec_horizon: int = 6  # h_e: control steps per chunk before the slow loop refreshes (paper: 0.6 s at 10 Hz)
    latency_steps: int = 1  # l: executed row = h_o - 1 + i + l (1: the target for the next control instant)
    seed: int = 0  # seeds the initial-noise generator at every reset (same seed, same rollout)
    record_attention: bool = False  # keep first-layer attention to visual vs force tokens per step
    incremental: bool = True  # run the denoiser only on prefix rows whose inputs changed (transformer; see above)

    def __post_init__(self) -> None:
        if self.mode not in ("auto", "closed_loop", "receding"):
            raise ConfigError(f"inference.mode: expected auto, closed_loop or receding, got {self.mode!r}")
        if self.exec_horizon < 1:
            raise ConfigError(f"inference.exec_horizon: expected >= 1, got {self.exec_horizon}")
        if self.latency_steps < 0:
            raise ConfigError(f"inference.latency_steps: expected >= 0, got {self.latency_steps}")

    def check(self, horizon: int, n_obs_steps: int) -> None:
        """The last row used, h_o - 1 + (h_e - 1) + l, must lie inside the chunk."""
        last = n_obs_steps + self.exec_horizon - 2 + self.latency_steps
        if last >= horizon:
            raise ConfigError(
                f"inference: expected h_o + h_e + l - 1 <= horizon {horizon}, got h_o={n_obs_steps}, "
                f"h_e={self.exec_horizon}, l={self.latency_steps}"
            )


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


def _ddim_coefs(schedule: NoiseSchedule, k: int, k_prev: int) -> tuple[float, float, float, float]:
    """The scalars `NoiseSchedule.ddim_step` computes for (k, k_prev): sqrt(abar), sqrt(1 - abar) and the same of k_prev."""
    abar = schedule.alphas_cumprod[k].item()
    abar_prev = schedule.alphas_cumprod[k_prev].item() if k_prev >= 0 else 1.0
    return math.sqrt(abar), math.sqrt(1.0 - abar), math.sqrt(abar_prev), math.sqrt(1.0 - abar_prev)


def _ddim_update(cfg: DiffusionConfig, coefs: tuple[float, float, float, float], out: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """`NoiseSchedule.ddim_step` with its scalars precomputed (same operations in the same order: bit-identical, tested)."""
    a, s, a_prev, s_prev = coefs
    if cfg.prediction == "eps":
        x0, eps = (x - s * out) / a, out
    elif cfg.prediction == "sample":
        x0, eps = out, (x - a * out) / s
    else:
        x0, eps = a * x - s * out, a * out + s * x
    if cfg.clip_sample:
        x0 = x0.clamp(-1.0, 1.0)
    return a_prev * x0 + s_prev * eps


def _block_params(blk: DecoderBlock) -> dict[str, Any]:
    """References (no copies) to one decoder block's parameters, as (weight, bias) pairs for
    `F.linear` and (shape, weight, bias, eps) for `F.layer_norm`. (Fusing the query and key/value
    projections into one matmul, or transposed weight copies, measured no faster here.)"""
    sa, ca, mlp = blk.self_attn, blk.cross_attn, blk.mlp
    assert isinstance(mlp[0], torch.nn.Linear) and isinstance(mlp[1], torch.nn.GELU) and isinstance(mlp[3], torch.nn.Linear)
    lin = lambda m: (m.weight, m.bias)  # noqa: E731
    return {"ln": [(n.normalized_shape, n.weight, n.bias, n.eps) for n in (blk.norm1, blk.norm2, blk.norm3)],
            "q": lin(sa.q), "kv": lin(sa.kv), "self_out": lin(sa.out), "cross_q": lin(ca.q), "cross_kv": lin(ca.kv),
            "cross_out": lin(ca.out), "mlp_in": lin(mlp[0]), "gelu": mlp[1].approximate, "mlp_out": lin(mlp[3])}  # fmt: skip


class _PrefixCache:
    """Incremental DDIM over a growing prefix of one chunk (see the module docstring).

    Mirrors `CausalTransformerDenoiser.forward` row-wise on the model's weights: functional ops
    (no module hooks), rows as 2-D (L, D) matrices, attention 4-D as the model has it (a 3-D
    call falls back to the slower unfused CPU kernel), all under `torch.inference_mode`: a fast
    step is ~1000 tiny ops, so per-op overhead is much of what it costs. Every layer but
    attention is per row, and a row attends only to itself and earlier rows, so rows [s0, L) can
    be computed from the cached keys/values of rows [0, s0). Cached per chunk:
      - per DDIM step and layer, the self-attention keys/values of the rows done so far
        (preallocated; a step writes its new rows in place, no concat);
      - per layer, the cross-attention memory [time, slow..., fast...] for all DDIM steps at
        once, (steps, 2, 1, heads, 1 + S + horizon, dk): the time-token part per step, the slow and
        the fast-token parts shared (fast tokens do not depend on the DDIM step, so their keys
        and values are computed once per fast step, not once per DDIM step);
      - the DDIM coefficients of the fixed time steps and the finished rows;
      - the fast tokens and the raw wrench rows they came from (`encode_fast` continues the GRU)."""

    def __init__(self, policy: Policy, slow: SlowContext) -> None:
        den = policy.model.denoiser
        assert isinstance(den, CausalTransformerDenoiser) and not den.training
        self.den, self.cfg = den, policy.schedule.cfg
        self.blocks = [_block_params(blk) for blk in den.blocks]
        steps = policy.schedule.timesteps()
        ratio = self.cfg.train_steps // self.cfg.inference_steps
        self.coefs = [_ddim_coefs(policy.schedule, k, k - ratio) for k in steps]
        self.n_mem = 1 + slow.tokens.shape[1]  # memory = [time, slow..., fast...]
        self.fast: torch.Tensor | None = None  # (1, n, D) fast tokens of the rows done so far
        self.wrench: np.ndarray | None = None  # (n, 6) raw wrench rows of the last `encode_fast` ...
        self.enc_fast: torch.Tensor | None = None  # ... and their tokens (1, n, D)
        self.gru_rows = 0  # wrench rows the last `encode_fast` ran the GRU on
        self.last_rows = 0  # rows the last `sample` ran the layers on (l - lag + 1 after the first step)
        h, d = den.horizon, den.action_pos.shape[-1]
        blk0 = den.blocks[0].self_attn
        self.heads, self.dk, self.d = blk0.h, blk0.dk, d
        self.dev = dev = den.action_pos.device
        with torch.inference_mode():
            self.done = torch.empty(h, den.head.out_features, device=dev)  # denoised rows (the first n valid)
            self.self_kv = [[torch.empty(2, 1, self.heads, h, self.dk, device=dev) for _ in den.blocks] for _ in steps]
            # the time tokens of all DDIM steps in one batch: (steps, D)
            t = den.mem_norm(den.time_mlp(sinusoidal_embedding(torch.tensor(steps, device=dev), den.time_dim)))
            self.mem: list[torch.Tensor] = []
            for blk, (k_slow, v_slow) in zip(den.blocks, slow.kv):
                t_k, t_v = blk.cross_attn.keys_values(t[None])  # (1, heads, steps, dk)
                mem = torch.empty(len(steps), 2, 1, self.heads, self.n_mem + h, self.dk, device=dev)
                mem[:, 0, :, :, 0], mem[:, 1, :, :, 0] = t_k.permute(2, 0, 1, 3), t_v.permute(2, 0, 1, 3)
                mem[:, 0, :, :, 1 : self.n_mem], mem[:, 1, :, :, 1 : self.n_mem] = k_slow, v_slow
                self.mem.append(mem)

    def encode_fast(self, policy: Policy, wrench: np.ndarray) -> torch.Tensor:
        """`policy.encode_fast(wrench)` (1, L, D), continuing the GRU from the previous call's
        hidden state after the leading rows whose raw wrench did not change (a GRU's output is its
        hidden state, and row j depends on rows <= j only). The first call of a chunk runs the
        padded GRU as `encode_fast` does; later calls run it on the changed rows (l - lag + 1), so
        new tokens match the one-shot encoding to float rounding, settled ones bit for bit (tested)."""
        with torch.inference_mode():
            s0 = 0
            if self.wrench is not None:
                n = min(len(self.wrench), len(wrench))
                diff = np.flatnonzero((self.wrench[:n] != wrench[:n]).any(axis=1))
                s0 = int(diff[0]) if diff.size else n
            if s0 == 0:
                fast = policy.encode_fast(wrench)
                self.gru_rows = policy.config.window.horizon
            elif s0 == len(wrench):
                fast = self.enc_fast[:, :s0]
                self.gru_rows = 0
            else:
                enc = policy.model.force_encoder
                w_n = policy.normalizer.normalize("wrench", torch.as_tensor(np.asarray(wrench[s0:], np.float32), device=self.dev)[None])
                new, _ = enc.gru(F.gelu(enc.inp(w_n)), self.enc_fast[:, s0 - 1][None].contiguous())
                fast = torch.cat([self.enc_fast[:, :s0], new], dim=1)
                self.gru_rows = len(wrench) - s0
        self.wrench, self.enc_fast = np.array(wrench, copy=True), fast
        return fast

    def _settled(self, fast: torch.Tensor) -> int:
        """How many leading rows have the same fast tokens as before (their activations are reused)."""
        if self.fast is None:
            return 0
        n = min(self.fast.shape[1], fast.shape[1])
        same = (self.fast[0, :n] == fast[0, :n]).all(dim=-1)
        return int(n if bool(same.all()) else int(torch.nonzero(~same)[0, 0]))

    def sample(self, fast: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Normalised prefix (1, L, A) for fast tokens (1, L, D) and the chunk's noise prefix (1, L, A)."""
        with torch.inference_mode():
            n = noise.shape[1]
            s0 = self._settled(fast)
            if n > s0:
                self._run(fast, noise, s0, n)
            self.fast = fast
        return self.done[None, :n].clone()  # outside inference mode: an ordinary tensor for the caller

    def _run(self, fast: torch.Tensor, noise: torch.Tensor, s0: int, n: int) -> None:
        den, heads, dk, d = self.den, self.heads, self.dk, self.d
        r, rows, m_end = n - s0, slice(s0, n), self.n_mem + n
        self.last_rows = r
        # new row j sees rows <= s0 + j; additive float masks (0 visible, -inf hidden)
        dev = self.dev
        hidden = torch.ones(r, n, dtype=torch.bool, device=dev).triu_(diagonal=s0 + 1)
        causal = torch.zeros(r, n, device=dev).masked_fill_(hidden, float("-inf"))
        cross_mask = torch.cat([torch.zeros(r, self.n_mem, device=dev), causal], dim=1)
        norm = den.mem_norm
        fast_new = F.layer_norm(fast[0, rows] + den.fast_pos[0, rows], norm.normalized_shape, norm.weight, norm.bias, norm.eps)
        for w, mem in zip(self.blocks, self.mem):  # fast tokens' memory keys/values, for every DDIM step at once
            mem[:, :, :, :, self.n_mem + s0 : m_end] = F.linear(fast_new, *w["cross_kv"]).view(1, r, 2, heads, dk).permute(2, 0, 3, 1, 4)
        pos = den.action_pos[0, rows]
        ln_out = (den.norm_out.normalized_shape, den.norm_out.weight, den.norm_out.bias, den.norm_out.eps)
        x = noise[0, rows]
        for s, coefs in enumerate(self.coefs):
            h_x = F.linear(x, den.action_in.weight, den.action_in.bias) + pos
            for w, kv, mem in zip(self.blocks, self.self_kv[s], self.mem):
                ln1, ln2, ln3 = w["ln"]
                h = F.layer_norm(h_x, *ln1)
                kv[:, :, :, rows] = F.linear(h, *w["kv"]).view(1, r, 2, heads, dk).permute(2, 0, 3, 1, 4)
                k, v = kv[:, :, :, :n].unbind(0)
                y = F.scaled_dot_product_attention(F.linear(h, *w["q"]).view(1, r, heads, dk).transpose(1, 2), k, v, attn_mask=causal)
                h_x = h_x + F.linear(y.transpose(1, 2).reshape(r, d), *w["self_out"])
                q = F.linear(F.layer_norm(h_x, *ln2), *w["cross_q"]).view(1, r, heads, dk).transpose(1, 2)
                mk, mv = mem[s, :, :, :, :m_end].unbind(0)
                y = F.scaled_dot_product_attention(q, mk, mv, attn_mask=cross_mask)
                h_x = h_x + F.linear(y.transpose(1, 2).reshape(r, d), *w["cross_out"])
                h_x = h_x + F.linear(F.gelu(F.linear(F.layer_norm(h_x, *ln3), *w["mlp_in"]), approximate=w["gelu"]), *w["mlp_out"])
            out = F.linear(F.layer_norm(h_x, *ln_out), den.head.weight, den.head.bias)
            x = _ddim_update(self.cfg, coefs, out, x)
        self.done[rows] = x


class Runner:
    """Shared bookkeeping: the observation history, the chunk schedule, the seeded noise."""

    def __init__(self, policy: Policy, cfg: InferenceConfig) -> None:
        w = policy.config.window
        cfg.check(w.horizon, w.n_obs_steps)
        self.policy, self.cfg = policy, cfg
        self.h_o, self.horizon, self.lag = w.n_obs_steps, w.horizon, w.fast_lag_steps
        self.model = policy.model
        self._attn = self.model.attention_modules()[:1] if cfg.record_attention else []
        if cfg.record_attention and not self._attn:
            raise ConfigError("inference.record_attention: this model has no attention layers (the U-Net baseline)")
        # attention figures need the weights of the full call, so recording turns the incremental path off
        self._incremental = cfg.incremental and not cfg.record_attention and isinstance(self.model.denoiser, CausalTransformerDenoiser)
        self._cache: _PrefixCache | None = None
        self.reset()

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
        return self.policy.encode_slow(images, np.stack([self.pos[j] for j in idx]), np.stack([self.quat[j] for j in idx]), wrench)

    def _refresh(self) -> None:
        """The slow loop: encode the newest slow observation, draw A^K, cache both."""
        self.chunk_start = self.step_index
        self.slow = self._encode_slow(self.chunk_start)
        self.noise = self.policy.initial_noise(self.generator)
        self._cache = _PrefixCache(self.policy, self.slow) if self._incremental else None

    def _sample(self, fast: torch.Tensor | None, noise: torch.Tensor) -> torch.Tensor:
        if self._cache is not None and fast is not None:
            return self._cache.sample(fast, noise)
        if not self._attn:
            return self.policy.sample(self.slow, fast, noise)
        shares: list[np.ndarray] = []
        n_q = noise.shape[1]

        def denoise(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
            out = self.model.denoise(x, k, self.slow, fast)
            shares.append(self._attention_split(self._attn[0].weights, n_q, fast is not None))
            return out

        for a in self._attn:
            a.record = True
        try:
            with torch.no_grad():
                x = ddim_sample(denoise, noise, self.policy.schedule)
        finally:
            for a in self._attn:
                a.record = False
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

    def act(self, obs: ObsRow) -> Target:
        raise NotImplementedError


class ConsistentRunner(Runner):
    """Paper Alg. 1 (see the module docstring); needs a model with a fast (SSL) force encoder."""

    def __init__(self, policy: Policy, cfg: InferenceConfig) -> None:
        if not policy.model.uses_fast:
            raise ConfigError(f"inference.mode: closed_loop needs a model with SSL (force_input 'fast'), got {policy.config.model.force_input!r}")
        super().__init__(policy, cfg)

    def fast_step(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The cached-slow part of step i: (fast tokens, normalised prefix chunk) of length h_o + i + l."""
        length = self.h_o + i + self.cfg.latency_steps
        rows = chunk_wrench_rows(self.wrench, self.chunk_start, self.h_o, length, self.lag)
        if self._cache is not None:
            fast = self._cache.encode_fast(self.policy, rows)
        else:
            fast = self.policy.encode_fast(rows)
        return fast, self._sample(fast, self.noise[:, :length])

    def act(self, obs: ObsRow) -> Target:
        self._push(obs)
        if self.slow is None or self.step_index - self.chunk_start >= self.cfg.exec_horizon:
            self._refresh()
        i = self.step_index - self.chunk_start
        _, chunk_n = self.fast_step(i)
        t = self.chunk_start
        chunk = self.policy.decode(chunk_n, self.pos[t], self.quat[t])
        return self._target(chunk, chunk_n.shape[1] - 1, i)


class RecedingHorizonRunner(Runner):
    """Open loop inside a chunk: one denoise per refresh, rows h_o - 1 + l + i executed for i < h_e."""

    def act(self, obs: ObsRow) -> Target:
        self._push(obs)
        if self.slow is None or self.step_index - self.chunk_start >= self.cfg.exec_horizon:
            self._refresh()
            fast = None
            if self.model.uses_fast:  # an SSL model run open loop: the newest wrench held over the chunk
                fast = self.policy.encode_fast(chunk_wrench_rows(self.wrench, self.chunk_start, self.h_o, self.horizon, self.lag))
            t = self.chunk_start
            self._chunk = self.policy.decode(self._sample(fast, self.noise), self.pos[t], self.quat[t])
        i = self.step_index - self.chunk_start
        return self._target(self._chunk, self.h_o - 1 + i + self.cfg.latency_steps, i)


def make_runner(policy: Policy, cfg: InferenceConfig | None = None) -> Runner:
    """ConsistentRunner for SSL models (mode auto / closed_loop), RecedingHorizonRunner otherwise; RDPRunner for RDP."""
    cfg = cfg or InferenceConfig()
    if policy.config.architecture == "rdp":  # RDP's slow-fast loop: latent per chunk, decoded with the newest force
        from irdp_model.rdp_runner import RDPRunner

        return RDPRunner(policy, cfg)
    closed = cfg.mode == "closed_loop" or (cfg.mode == "auto" and policy.model.uses_fast)
    return ConsistentRunner(policy, cfg) if closed else RecedingHorizonRunner(policy, cfg)
