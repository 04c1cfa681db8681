"""The ImplicitRDP network (paper Sec. III-B, Fig. architecture) and the DP baseline's U-Net.

Reads top to bottom: configuration, vision encoder (ResNet-18 with GroupNorm), force encoder
(causal GRU), attention, the causal transformer denoiser, the 1D conv U-Net of the Diffusion
Policy baseline, and `ImplicitRDP`, which ties them together behind the three calls the
consistent-inference runner (Alg. 1) makes:

    slow = model.encode_slow(images, proprio)   # once per chunk -> SlowContext (tokens + per-layer K/V)
    fast = model.encode_fast(wrench)            # (B, L, D), each token sees only wrench[:, :s+1]
    out  = model.denoise(noisy, k, slow, fast)  # (B, L, A) v / eps / x0 per DiffusionConfig

and their incremental mode (the transformer's streaming fast step, the same forward code):

    cache = model.new_cache(slow, schedule.timesteps())          # per chunk: K/V caches, per-chunk constants
    fast_new = model.encode_fast(wrench[:, s0:], state=fast[:, s0 - 1])   # the GRU continued from row s0 - 1
    out_new = model.denoise(noisy[:, s0:], k, slow, fast_new, cache.steps[i], s0)  # rows s0.. of DDIM step i

Inputs are normalised (see `Policy`): images float in [0, 1] (B, h_o, 3, H, W), proprioception
(B, h_o, P), wrench (B, L, 6), noisy chunk (B, L, A), k (B,) long.

Causality (what makes closed-loop streaming possible): action token s attends to the time token
and all slow tokens, to fast (force) tokens j <= s, and to action tokens j <= s. Every other
layer is per-position, so for any L <= horizon `denoise` on the first L positions returns the
first L rows of the full-length call, and rows s0.. can be computed from the cached keys/values
of rows < s0 (the incremental mode). Slow tokens never change inside a chunk, so their
cross-attention keys/values are computed once in `encode_slow` and reused by every `denoise`.

Choices: pooled ResNet features (one token per frame) rather than spatial tokens: the slow
encoder dominates CPU cost and pooled tokens keep cross-attention tiny, as in diffusion_policy
and RDP. Memory = [time, slow, fast] in one softmax, so attention to vision vs force is
comparable (the paper's attention figure). Pre-LN blocks for stable training.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from irdp_data.errors import ConfigError

__all__ = ["ModelConfig", "SlowContext", "KVCache", "DenoiserCache", "ResNet18GN", "ForceGRU", "ImplicitRDP"]


@dataclass
class ModelConfig:
    """Network shape and variant switches (one code path for every variant)."""

    denoiser: Literal["transformer", "unet"] = "transformer"  # unet: the CNN Diffusion Policy baseline
    force_input: Literal["fast", "slow", "none"] = (
        "fast"  # fast: SSL; slow: force as slow obs (w/o SSL); none: vision only
    )
    d_model: int = 192  # token width of the transformer (paper preset: 768)
    n_layers: int = 4  # decoder blocks (paper preset: 7)
    n_heads: int = 4  # attention heads (paper preset: 4)
    mlp_ratio: int = 4  # MLP hidden width = mlp_ratio * d_model
    dropout: float = 0.1  # attention / MLP dropout
    vision_width: int = 32  # ResNet-18 base width (64 is the standard network, paper preset; 32 is ~4x cheaper)
    vision_keypoints: int = (
        0  # K > 0: add K spatial-softmax keypoints (x, y) to the pooled features (where, not only what)
    )
    unet_dims: tuple[int, ...] = (128, 256)  # U-Net channel widths per level (DP baseline)
    unet_kernel: int = 5  # U-Net temporal kernel size
    time_dim: int = 128  # sinusoidal diffusion-step embedding width

    def __post_init__(self) -> None:
        if self.d_model % self.n_heads:
            raise ConfigError(f"model.d_model: expected a multiple of n_heads={self.n_heads}, got {self.d_model}")
        if self.vision_width < 16 or self.vision_width % 16:
            raise ConfigError(f"model.vision_width: expected a multiple of 16, got {self.vision_width}")
        if self.vision_keypoints < 0:
            raise ConfigError(f"model.vision_keypoints: expected >= 0, got {self.vision_keypoints}")
        if self.denoiser == "unet" and self.force_input == "fast":
            raise ConfigError(
                "model.force_input: expected 'slow' or 'none' with the unet denoiser (it is not causal), got 'fast'"
            )


# --------------------------------------------------------------------------------------------
# Vision: ResNet-18 with GroupNorm (BatchNorm statistics break with small, correlated batches
# and with EMA weights; diffusion_policy makes the same swap).


def _gn(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, channels // 16), channels)


class _BasicBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.norm1 = _gn(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.norm2 = _gn(c_out)
        self.skip = (
            nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), _gn(c_out))
            if stride != 1 or c_in != c_out
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.norm1(self.conv1(x)))
        return F.relu(self.norm2(self.conv2(y)) + self.skip(x))


class SpatialSoftmax(nn.Module):
    """K keypoints of a feature map: per learned 1x1-conv channel, the softmax-weighted mean image
    position (x, y) in [-1, 1] (Levine et al. 2016; the robomimic / diffusion_policy image encoder).
    A global average pool keeps what is seen and loses where; the keypoints keep where."""

    def __init__(self, channels: int, keypoints: int) -> None:
        super().__init__()
        self.logits = nn.Conv2d(channels, keypoints, 1)

    def forward(self, fmap: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) -> (N, 2K): the x of every keypoint, then the y."""
        h, w = fmap.shape[-2:]
        p = self.logits(fmap).flatten(2).softmax(-1)  # (N, K, H*W)
        ys, xs = torch.meshgrid(
            torch.linspace(-1.0, 1.0, h, device=fmap.device),
            torch.linspace(-1.0, 1.0, w, device=fmap.device),
            indexing="ij",
        )
        return torch.cat([(p * xs.reshape(-1)).sum(-1), (p * ys.reshape(-1)).sum(-1)], dim=-1)


class ResNet18GN(nn.Module):
    """ResNet-18 topology (2-2-2-2 basic blocks), GroupNorm, global average pool [+ spatial-softmax keypoints]; random init."""

    def __init__(self, width: int = 64, keypoints: int = 0) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(3, width, 7, 2, 3, bias=False), _gn(width), nn.ReLU(), nn.MaxPool2d(3, 2, 1)
        )
        layers, c = [], width
        for i, c_out in enumerate((width, 2 * width, 4 * width, 8 * width)):
            layers += [_BasicBlock(c, c_out, 1 if i == 0 else 2), _BasicBlock(c_out, c_out, 1)]
            c = c_out
        self.layers = nn.Sequential(*layers)
        self.keypoints = SpatialSoftmax(c, keypoints) if keypoints else None
        self.out_dim = c + 2 * keypoints

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) in [0, 1] -> (N, 8 * width + 2 * keypoints)."""
        fmap = self.layers(self.stem(images * 2.0 - 1.0))
        pooled = fmap.mean(dim=(2, 3))
        return pooled if self.keypoints is None else torch.cat([pooled, self.keypoints(fmap)], dim=-1)


# --------------------------------------------------------------------------------------------
# Force: a GRU, so fast token s is a function of wrench[:s+1] only.


class ForceGRU(nn.Module):
    def __init__(self, d_model: int, horizon: int) -> None:
        super().__init__()
        self.horizon = horizon
        self.inp = nn.Linear(6, d_model)
        self.gru = nn.GRU(d_model, d_model, batch_first=True)

    def forward(self, wrench: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        """(B, L, 6) normalised wrench, L <= horizon -> (B, L, D).

        Without `state`: rows 0 .. L - 1, padded to the horizon and cut back, for the reason given
        in CausalTransformerDenoiser: the GRU is causal, and equal shapes make the first L outputs
        bit-identical. With `state` (B, D), the token of the row before wrench[:, 0] (a GRU's
        output is its hidden state): the GRU continues from there on these rows only (the
        incremental mode; equal to the one-shot tokens to float rounding, tested)."""
        n = wrench.shape[1]
        if n > self.horizon:
            raise ValueError(f"encode_fast: expected at most {self.horizon} wrench rows, got {n}")
        if state is not None:
            return self.gru(F.gelu(self.inp(wrench)), state[None].contiguous())[0]
        out, _ = self.gru(F.gelu(self.inp(F.pad(wrench, (0, 0, 0, self.horizon - n)))))
        return out[:, :n]


def sinusoidal_embedding(k: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=k.device, dtype=torch.float32) / half)
    angles = k.float()[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


# --------------------------------------------------------------------------------------------
# Attention with masks and a key/value cache (the incremental mode of the denoiser).


class KVCache:
    """Keys and values of one self-attention layer, (2, B, heads, capacity, dk) preallocated:
    rows [0, length) are valid. `write(pos, kv)` stores the new rows' keys/values at pos ..
    (overwriting any from pos on) and returns those of rows [0, pos + r), so a query row sees
    the earlier rows without recomputing them."""

    def __init__(self, buffer: torch.Tensor) -> None:
        self.buffer, self.length = buffer, 0

    def write(self, pos: int, kv: torch.Tensor) -> torch.Tensor:
        end = self.take(pos, kv.shape[3])
        self.buffer[:, :, :, pos:end] = kv
        return self.buffer[:, :, :, :end]

    def take(self, pos: int, rows: int) -> int:
        """Marks rows pos .. pos + rows - 1 as written (by `write`, or by a kernel straight into the buffer); their end."""
        if pos > self.length:
            raise ValueError(f"KVCache.write: rows [0, {self.length}) are cached, got position {pos}")
        self.length = pos + rows
        return self.length


# The hot layers below are written for the incremental fast step, ~1000 ops on 1-3 rows, whose
# cost is mostly per-op overhead on a CPU (measured here): they reach submodules and parameters
# through the `_modules` / `_parameters` dicts (an `nn.Module.__getattr__` costs ~1 us), call
# functional ops and each other's `forward` (a module call's hook dispatch costs as much as a
# 1-row matmul), skip dropout's call in eval, and keep the tokens as a 2-D (B * L, D) matrix
# (a 1-row matmul on a 3-D input is slower). Same ops on the same parameters in training; the
# state_dict is unchanged.


def _linear(m: nn.Module, x: torch.Tensor) -> torch.Tensor:
    p = m._parameters
    return F.linear(x, p["weight"], p["bias"])


def _layer_norm(m: nn.Module, x: torch.Tensor) -> torch.Tensor:
    p = m._parameters
    return torch.layer_norm(x, m.normalized_shape, p["weight"], p["bias"], m.eps)


class Attention(nn.Module):
    """Multi-head attention; with `record` (a list) a call also keeps its softmax weights (B, heads, Lq, Lk) for figures."""

    def __init__(self, d_model: int, n_heads: int, dropout: float) -> None:
        super().__init__()
        self.h, self.dk = n_heads, d_model // n_heads
        self.q = nn.Linear(d_model, d_model)
        self.kv = nn.Linear(d_model, 2 * d_model)
        self.out = nn.Linear(d_model, d_model)
        self.dropout = dropout

    def keys_values(self, x: torch.Tensor, batch: int | None = None) -> torch.Tensor:
        """(B, L, D), or rows (B * L, D) with `batch` = B -> keys and values stacked, (2, B, heads, L, dk)."""
        b = x.shape[0] if batch is None else batch
        return _linear(self._modules["kv"], x).view(b, -1, 2, self.h, self.dk).permute(2, 0, 3, 1, 4)

    def forward(
        self,
        x: torch.Tensor,
        batch: int,
        mask: torch.Tensor | None,
        kv: torch.Tensor | None = None,
        cache: KVCache | None = None,
        pos: int = 0,
        record: list[torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """x (B * Lq, D), the rows of `batch` = B sequences, attends where mask (Lq, Lk) is True (None:
        everywhere) to kv, (2, B, heads, Lk, dk) or a (keys, values) pair (cross-attention) or, when kv is None, to its own
        keys/values (self-attention); with a cache, x holds rows pos .. pos + Lq - 1 of each
        sequence and also attends to the cached rows before pos. With `record`, the softmax weights
        are formed explicitly (the fused kernel does not return them) and appended to it. Returns (B * Lq, D)."""
        if kv is None:  # self-attention (`keys_values`, inlined: this is the hot path)
            p = self._modules["kv"]._parameters
            kv = F.linear(x, p["weight"], p["bias"]).view(batch, -1, 2, self.h, self.dk).permute(2, 0, 3, 1, 4)
        if cache is not None:
            kv = cache.write(pos, kv)
        k, v = kv if type(kv) is tuple else kv.unbind(0)
        p, n = self._modules["q"]._parameters, x.shape[0] // batch
        q = F.linear(x, p["weight"], p["bias"])
        # (B, heads, Lq, dk); with one query row the head split is a view, no transpose needed
        q = q.view(batch, self.h, 1, self.dk) if n == 1 else q.view(batch, n, self.h, self.dk).transpose(1, 2)
        if record is not None:
            logits = (q @ k.transpose(-1, -2)) / math.sqrt(self.dk)
            w = logits if mask is None else logits.masked_fill(~mask, float("-inf"))
            w = w.softmax(-1)
            record.append(w.detach())
            y = w @ v
        else:
            y = F.scaled_dot_product_attention(
                q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0
            )
        p = self._modules["out"]._parameters
        return F.linear((y if n == 1 else y.transpose(1, 2)).reshape(x.shape), p["weight"], p["bias"])


class DecoderBlock(nn.Module):
    """Pre-LN: causal self-attention among actions, masked cross-attention to memory, MLP."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.self_attn = Attention(d, cfg.n_heads, cfg.dropout)
        self.cross_attn = Attention(d, cfg.n_heads, cfg.dropout)
        self.mlp = nn.Sequential(
            nn.Linear(d, cfg.mlp_ratio * d), nn.GELU(), nn.Dropout(cfg.dropout), nn.Linear(cfg.mlp_ratio * d, d)
        )
        self.drop = nn.Dropout(cfg.dropout)
        # the int4 fast path's one-call layer for the incremental step of one sequence (irdp_model/fast_path.py
        # sets it on its converted copy; the same math as below to float rounding)
        self.fused = None

    def forward(
        self,
        x: torch.Tensor,
        batch: int,
        mem_kv: torch.Tensor,
        self_mask: torch.Tensor | None,
        cross_mask: torch.Tensor | None,
        cache: KVCache | None = None,
        pos: int = 0,
        record: list[torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """x (B * L, D): rows pos .. pos + L - 1 of `batch` = B sequences (pos > 0 only with a cache
        of the earlier rows' self-attention K/V). The one definition of the layer: training, the
        one-shot and the cached step run it; `record` (a list) also keeps the cross-attention
        weights; `fused` is its checked int4 kernel for one sequence's cached step."""
        m, train = self._modules, self.training
        if self.fused is not None and cache is not None and batch == 1 and not train and record is None:
            return self.fused(x, mem_kv, cross_mask, cache, pos)
        n1, n2, n3 = m["norm1"], m["norm2"], m["norm3"]
        shape = n1.normalized_shape
        p = n1._parameters
        y = m["self_attn"].forward(
            torch.layer_norm(x, shape, p["weight"], p["bias"], n1.eps), batch, self_mask, cache=cache, pos=pos
        )
        x = x + (m["drop"](y) if train else y)
        p = n2._parameters
        y = m["cross_attn"].forward(
            torch.layer_norm(x, shape, p["weight"], p["bias"], n2.eps), batch, cross_mask, kv=mem_kv, record=record
        )
        x = x + (m["drop"](y) if train else y)
        fc1, act, fc_drop, fc2 = m["mlp"]._modules.values()
        p, p1, p2 = n3._parameters, fc1._parameters, fc2._parameters
        y = F.gelu(
            F.linear(torch.layer_norm(x, shape, p["weight"], p["bias"], n3.eps), p1["weight"], p1["bias"]),
            approximate=act.approximate,
        )
        y = F.linear(fc_drop(y) if train else y, p2["weight"], p2["bias"])
        return x + (m["drop"](y) if train else y)


@dataclass
class SlowContext:
    """What `encode_slow` returns: slow tokens (B, S, D) and, for the transformer, each layer's
    cross-attention keys/values of those tokens, (2, B, heads, S, dk) (computed once, reused for
    every denoise call)."""

    tokens: torch.Tensor
    kv: list[torch.Tensor] = field(default_factory=list)


class DenoiserCache:
    """The incremental state of one chunk for `CausalTransformerDenoiser.forward(..., cache=, pos=)`,
    made by `new_cache(slow, timesteps)`; `steps[s]` is what the call at DDIM step s takes.

    Per chunk constants, computed here once: per layer the cross-attention memory [time, slow...,
    fast...] of every DDIM step at once, (2, steps, B, heads, 1 + S + horizon, dk): the time
    token's K/V per step, the slow tokens' (from `SlowContext.kv`) shared. The fast tokens' K/V
    do not depend on the DDIM step either: the first call that brings new fast tokens writes
    them for all steps, the other DDIM steps of that fast step find them there. Per DDIM step and
    layer, the self-attention K/V of the rows done so far (`KVCache`)."""

    def __init__(self, den: CausalTransformerDenoiser, slow: SlowContext, timesteps: list[int]) -> None:
        if not slow.kv:
            raise ValueError("new_cache: the slow context has no keys/values (use ImplicitRDP.encode_slow)")
        b, s = slow.tokens.shape[:2]
        blk0 = den.blocks[0].self_attn
        heads, dk, h = blk0.h, blk0.dk, den.horizon
        dev, dt = slow.tokens.device, slow.tokens.dtype
        self.slow, self.timesteps, self.n_mem = slow, list(timesteps), 1 + s
        time = den.time_tokens(torch.tensor(self.timesteps, device=dev))  # (steps, 1, D): all DDIM steps in one batch
        self.memory: list[torch.Tensor] = []
        for blk, kv_slow in zip(den.blocks, slow.kv):
            mem = torch.empty(2, len(self.timesteps), b, heads, self.n_mem + h, dk, device=dev, dtype=dt)
            mem[:, :, :, :, :1] = blk.cross_attn.keys_values(time)[:, :, None]
            mem[:, :, :, :, 1 : self.n_mem] = kv_slow[:, None]
            self.memory.append(mem)
        self.steps = [
            _StepCache(self, i, [KVCache(torch.empty(2, b, heads, h, dk, device=dev, dtype=dt)) for _ in den.blocks])
            for i in range(len(self.timesteps))
        ]
        self.fast_rows = 0  # memory rows of fast tokens that are valid
        # per fast step: the (fast tokens, pos, rows) of the call, each step's per-layer memory (K, V) and the masks
        self.src: tuple[torch.Tensor | None, int, int] | None = None
        self.views: list[list[tuple[torch.Tensor, torch.Tensor]]] = []
        self.masks: tuple[torch.Tensor | None, torch.Tensor | None] = (None, None)
        self.action_pos = den.action_pos[:, :0]  # ... and the rows' position embeddings


@dataclass
class _StepCache:
    """What one DDIM step's incremental call takes: its chunk's shared state and its own self-attention K/V per layer."""

    chunk: DenoiserCache
    index: int  # the DDIM step: timesteps[index]
    self_kv: list[KVCache]


class CausalTransformerDenoiser(nn.Module):
    """One-shot (no cache): a prefix (L < horizon) is zero-padded to the full horizon and the
    output cut back to L. The masks hide the padding from earlier positions (exp(-inf) = 0
    whatever the padded values), and equal shapes make every floating-point reduction identical,
    so the first L rows equal the full-length call bit for bit. Padding only the keys is not
    enough: CPU kernels for matmul and attention change their accumulation order with the number
    of rows (measured: nn.Linear(256, 1024) on 1..10 rows of one sample differs from the same
    rows inside 16).

    Incremental (a `DenoiserCache` step and a position pos): the call gets rows pos .. pos + r - 1
    only and runs every layer on those r rows, the earlier rows entering through the cached
    self-attention K/V and fast-token memory. Every layer but attention is per row and a row sees
    only itself and earlier rows, so the output equals the one-shot call's rows to float rounding
    (different matmul shapes, so not bit for bit; tested to 1e-5)."""

    def __init__(self, cfg: ModelConfig, action_dim: int, horizon: int) -> None:
        super().__init__()
        d = cfg.d_model
        self.action_in = nn.Linear(action_dim, d)
        self.action_pos = nn.Parameter(torch.zeros(1, horizon, d))
        # only SSL models have fast tokens (an unused parameter would stall DDP's gradient reduction)
        self.fast_pos = nn.Parameter(torch.zeros(1, horizon, d)) if cfg.force_input == "fast" else None
        self.time_mlp = nn.Sequential(nn.Linear(cfg.time_dim, d), nn.GELU(), nn.Linear(d, d))
        self.mem_norm = nn.LayerNorm(d)
        self.blocks = nn.ModuleList(DecoderBlock(cfg) for _ in range(cfg.n_layers))
        self.norm_out = nn.LayerNorm(d)
        self.head = nn.Linear(d, action_dim)
        self.time_dim, self.horizon = cfg.time_dim, horizon
        nn.init.normal_(self.action_pos, std=0.02)
        if self.fast_pos is not None:
            nn.init.normal_(self.fast_pos, std=0.02)

    def slow_kv(self, slow_tokens: torch.Tensor) -> list[torch.Tensor]:
        mem = self.mem_norm(slow_tokens)
        return [blk.cross_attn.keys_values(mem) for blk in self.blocks]

    def time_tokens(self, k: torch.Tensor) -> torch.Tensor:
        """Diffusion steps (B,) -> normalised time tokens (B, 1, D), the first memory token."""
        return self.mem_norm(self.time_mlp(sinusoidal_embedding(k, self.time_dim))[:, None])

    def fast_tokens(self, fast: torch.Tensor, pos: int) -> torch.Tensor:
        """Fast tokens (B, L, D) of rows pos .. -> normalised memory tokens."""
        return self.mem_norm(fast + self.fast_pos[:, pos : pos + fast.shape[1]])

    def new_cache(self, slow: SlowContext, timesteps: list[int]) -> DenoiserCache:
        """Incremental state for one chunk denoised with DDIM steps `timesteps` from context `slow`."""
        return DenoiserCache(self, slow, timesteps)

    def forward(
        self,
        noisy: torch.Tensor,
        k: torch.Tensor,
        slow: SlowContext,
        fast: torch.Tensor | None,
        cache: _StepCache | None = None,
        pos: int = 0,
        record: dict[int, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """noisy (B, L, A), fast (B, L, D) -> (B, L, A). Without a cache: rows 0 .. L - 1 (pos must be 0).
        With `cache` (a `DenoiserCache.steps` entry: its DDIM step's time token is in the cache, k
        is not read): rows pos .. pos + L - 1, given that the cache holds rows [0, pos) of this chunk.
        `record`: layer index -> filled with that layer's cross-attention weights (see `Attention`)."""
        n = noisy.shape[1]
        if fast is not None and fast.shape[1] != n:
            raise ValueError(f"denoise: expected {n} fast tokens for {n} action tokens, got {fast.shape[1]}")
        if pos + n > self.horizon:
            raise ValueError(f"denoise: expected rows up to the horizon {self.horizon}, got {pos} + {n}")
        if (fast is not None) != (self._parameters.get("fast_pos") is not None):
            raise ValueError(
                f"denoise: fast tokens {'given to a model without SSL' if fast is not None else 'missing for an SSL model'}"
            )
        if cache is None:
            if pos:
                raise ValueError("denoise: a position needs a cache of the rows before it")
            mems, self_mask, cross_mask, rows = self._one_shot_memory(k, slow, fast)
            if n < rows:
                noisy = F.pad(noisy, (0, 0, 0, rows - n))
            kvs: list[KVCache | None] = [None] * len(self.blocks)
        else:
            mems, self_mask, cross_mask = self._cached_memory(cache, slow, fast, pos, n)
            kvs = cache.self_kv
        m, (b, rows) = self._modules, noisy.shape[:2]
        action_pos = (
            self._parameters["action_pos"] if cache is None else cache.chunk.action_pos
        )  # the latter: rows pos .. pos + n - 1
        x = (_linear(m["action_in"], noisy) + action_pos).view(b * rows, -1)
        for i, (blk, mem, kv) in enumerate(zip(m["blocks"], mems, kvs)):
            kept = [] if record is not None and i in record else None
            x = blk.forward(x, b, mem, self_mask, cross_mask, kv, pos, kept)
            if kept:
                record[i] = kept[0]
        out = _linear(m["head"], _layer_norm(m["norm_out"], x)).view(b, rows, -1)
        return out if rows == n else out[:, :n]  # cut after the head: a 1-row matmul rounds differently

    def _one_shot_memory(self, k: torch.Tensor, slow: SlowContext, fast: torch.Tensor | None):
        """Per layer memory K/V [time, slow..., fast...] and the masks of the padded horizon."""
        h, dev = self.horizon, slow.tokens.device
        extra = self.time_tokens(k)  # (B, 1, D), always visible
        if fast is not None:
            extra = torch.cat([extra, self.fast_tokens(F.pad(fast, (0, 0, 0, h - fast.shape[1])), 0)], dim=1)
        s = slow.tokens.shape[1]
        causal = torch.ones(h, h, dtype=torch.bool, device=dev).tril()
        cross_mask = torch.cat(
            [torch.ones(h, 1 + s, dtype=torch.bool, device=dev), causal[:, : h if fast is not None else 0]], dim=1
        )
        mems = []
        for blk, kv_slow in zip(self.blocks, slow.kv or self.slow_kv(slow.tokens)):
            kv_ex = blk.cross_attn.keys_values(extra)
            mems.append(torch.cat([kv_ex[:, :, :, :1], kv_slow, kv_ex[:, :, :, 1:]], dim=3))  # [time, slow..., fast...]
        return mems, causal, cross_mask, h

    def _cached_memory(self, cache: _StepCache, slow: SlowContext, fast: torch.Tensor | None, pos: int, n: int):
        """Per layer memory (K, V) of this DDIM step up to fast row pos + n - 1 and the masks of rows
        pos .. pos + n - 1. The first DDIM step of a fast step (new fast tokens or rows) writes the
        fast tokens' K/V for every step and slices every step's memory; the others look them up."""
        chunk = cache.chunk
        if chunk.slow is not slow:
            raise ValueError("denoise: the cache was made for another slow context")
        src = chunk.src
        if src is None or src[0] is not fast or src[1] != pos or src[2] != n:
            end = pos + n
            if fast is not None:
                if pos > chunk.fast_rows:
                    raise ValueError(f"denoise: fast rows [0, {chunk.fast_rows}) are cached, got position {pos}")
                tok = self.fast_tokens(fast, pos)
                for blk, mem in zip(self.blocks, chunk.memory):  # once for every DDIM step
                    mem[:, :, :, :, chunk.n_mem + pos : chunk.n_mem + end] = blk.cross_attn.keys_values(tok)[:, None]
                chunk.fast_rows = end
            m_end = chunk.n_mem + (end if fast is not None else 0)
            per_layer = []  # one slice per layer, split into the steps' (K, V): 4 ops a layer, not 3 a step and layer
            for mem in chunk.memory:
                keys, values = mem[:, :, :, :, :m_end].unbind(0)
                per_layer.append(list(zip(keys.unbind(0), values.unbind(0))))
            chunk.views = [list(step) for step in zip(*per_layer)]
            chunk.masks = (None, None)  # one new row sees every cached row and itself: no mask
            if n > 1:
                self_mask = torch.ones(n, end, dtype=torch.bool, device=slow.tokens.device).tril(diagonal=pos)
                visible = torch.ones(n, chunk.n_mem, dtype=torch.bool, device=self_mask.device)
                chunk.masks = (self_mask, torch.cat([visible, self_mask] if fast is not None else [visible], dim=1))
            chunk.action_pos = self.action_pos[:, pos:end]
            chunk.src = (fast, pos, n)
        return chunk.views[cache.index], *chunk.masks


# --------------------------------------------------------------------------------------------
# The DP baseline's denoiser: 1D temporal conv U-Net with FiLM conditioning (Chi et al. 2023).


class _ConvBlock(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, kernel: int) -> None:
        super().__init__(nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(8, c_out), nn.Mish())


class _FiLMResBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int) -> None:
        super().__init__()
        self.block1, self.block2 = _ConvBlock(c_in, c_out, kernel), _ConvBlock(c_out, c_out, kernel)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond)[:, :, None].chunk(2, dim=1)
        return self.block2(self.block1(x) * scale + bias) + self.skip(x)


class ConvUnetDenoiser(nn.Module):
    def __init__(self, cfg: ModelConfig, action_dim: int, horizon: int, n_slow_tokens: int) -> None:
        super().__init__()
        dims = (action_dim, *cfg.unet_dims)
        if horizon % (2 ** (len(cfg.unet_dims) - 1)):
            raise ConfigError(
                f"window.horizon: expected a multiple of {2 ** (len(cfg.unet_dims) - 1)} for the U-Net, got {horizon}"
            )
        self.time_dim = cfg.time_dim
        self.time_mlp = nn.Sequential(
            nn.Linear(cfg.time_dim, 4 * cfg.time_dim), nn.Mish(), nn.Linear(4 * cfg.time_dim, cfg.time_dim)
        )
        cond = cfg.time_dim + n_slow_tokens * cfg.d_model
        kk = cfg.unet_kernel
        self.down = nn.ModuleList()
        for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
            last = i == len(dims) - 2
            self.down.append(
                nn.ModuleList(
                    [
                        _FiLMResBlock(a, b, cond, kk),
                        _FiLMResBlock(b, b, cond, kk),
                        nn.Conv1d(b, b, 3, 2, 1) if not last else nn.Identity(),
                    ]
                )
            )
        mid = dims[-1]
        self.mid = nn.ModuleList([_FiLMResBlock(mid, mid, cond, kk), _FiLMResBlock(mid, mid, cond, kk)])
        self.up = nn.ModuleList()
        rev = list(reversed(dims[1:]))
        for a, b in zip(rev[:-1], rev[1:]):
            self.up.append(
                nn.ModuleList(
                    [
                        _FiLMResBlock(2 * a, b, cond, kk),
                        _FiLMResBlock(b, b, cond, kk),
                        nn.ConvTranspose1d(b, b, 4, 2, 1),
                    ]
                )
            )
        self.final = nn.Sequential(_ConvBlock(dims[1], dims[1], kk), nn.Conv1d(dims[1], action_dim, 1))

    def forward(
        self, noisy: torch.Tensor, k: torch.Tensor, slow: SlowContext, fast: torch.Tensor | None
    ) -> torch.Tensor:
        cond = torch.cat([self.time_mlp(sinusoidal_embedding(k, self.time_dim)), slow.tokens.flatten(1)], dim=-1)
        x = noisy.transpose(1, 2)
        skips = []
        for res1, res2, down in self.down:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for res in self.mid:
            x = res(x, cond)
        for res1, res2, up in self.up:
            x = up(res2(res1(torch.cat([x, skips.pop()], dim=1), cond), cond))
        return self.final(x).transpose(1, 2)


# --------------------------------------------------------------------------------------------
# The whole network.


class ImplicitRDP(nn.Module):
    """Slow encoder (vision + proprioception [+ force when force_input == 'slow']), fast encoder
    (GRU, SSL only) and a denoiser. See the module docstring for the call sequence."""

    def __init__(
        self,
        cfg: ModelConfig,
        *,
        action_dim: int,
        proprio_dim: int,
        horizon: int,
        n_obs_steps: int,
        use_images: bool = True,
        fast_lag_steps: int = 0,
    ) -> None:
        super().__init__()
        self.cfg, self.horizon, self.n_obs_steps = cfg, horizon, n_obs_steps
        self.fast_lag_steps = fast_lag_steps  # the window's wrench rows lag the chunk rows by this
        d = cfg.d_model
        self.vision = ResNet18GN(cfg.vision_width, cfg.vision_keypoints) if use_images else None
        self.vision_proj = nn.Linear(self.vision.out_dim, d) if self.vision is not None else None
        self.proprio_proj = nn.Linear(proprio_dim, d)
        self.slow_force_proj = nn.Linear(6, d) if cfg.force_input == "slow" else None
        n_slow = n_obs_steps * (1 + int(use_images) + int(cfg.force_input == "slow"))
        self.slow_pos = nn.Parameter(torch.randn(1, n_slow, d) * 0.02)
        self.force_encoder = ForceGRU(d, horizon) if cfg.force_input == "fast" else None
        if cfg.denoiser == "transformer":
            self.denoiser: nn.Module = CausalTransformerDenoiser(cfg, action_dim, horizon)
        else:
            self.denoiser = ConvUnetDenoiser(cfg, action_dim, horizon, n_slow)

    @property
    def uses_fast(self) -> bool:
        """True for SSL models: the force enters as a fast sequence aligned with the chunk."""
        return self.force_encoder is not None

    def encode_slow(
        self, images: torch.Tensor | None, proprio: torch.Tensor, wrench: torch.Tensor | None = None
    ) -> SlowContext:
        """images (B, h_o, 3, H, W) in [0, 1] or None, proprio (B, h_o, P), wrench (B, h_o, 6) only for
        force_input == 'slow'. Token order: [image_1..h_o, proprio_1..h_o, force_1..h_o]."""
        tokens = []
        if self.vision is not None:
            if images is None:
                raise ValueError("encode_slow: this model was trained with images")
            b, t = images.shape[:2]
            feats = self.vision(images.flatten(0, 1)).view(b, t, -1)
            tokens.append(self.vision_proj(feats))
        tokens.append(self.proprio_proj(proprio))
        if self.slow_force_proj is not None:
            if wrench is None:
                raise ValueError("encode_slow: force_input == 'slow' needs the observed wrench (B, h_o, 6)")
            tokens.append(self.slow_force_proj(wrench))
        slow = torch.cat(tokens, dim=1) + self.slow_pos
        kv = self.denoiser.slow_kv(slow) if isinstance(self.denoiser, CausalTransformerDenoiser) else []
        return SlowContext(tokens=slow, kv=kv)

    def encode_fast(self, wrench: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor | None:
        """(B, L, 6) normalised wrench -> (B, L, D) causal fast tokens; None for models without SSL.
        `state` (B, D): continue from the token of the row before wrench[:, 0] (see ForceGRU)."""
        return self.force_encoder(wrench, state) if self.force_encoder is not None else None

    def denoise(
        self,
        noisy: torch.Tensor,
        k: torch.Tensor,
        slow: SlowContext,
        fast: torch.Tensor | None,
        cache: _StepCache | None = None,
        pos: int = 0,
        record: dict[int, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """(B, L, A) noisy chunk prefix (L <= horizon), k (B,) diffusion steps -> (B, L, A) model output.
        With `cache` (an entry of `new_cache(...).steps`, transformer only): rows pos .. pos + L - 1.
        `record` (transformer only): {layer: ...} gets those layers' cross-attention weights
        (B, heads, L, memory), memory laid out as `memory_layout` says."""
        if cache is None and not pos and record is None:
            return self.denoiser(noisy, k, slow, fast)
        return self.denoiser(noisy, k, slow, fast, cache, pos, record)

    def new_cache(self, slow: SlowContext, timesteps: list[int]) -> DenoiserCache:
        """The incremental denoiser's state for one chunk (transformer only; see DenoiserCache)."""
        if not isinstance(self.denoiser, CausalTransformerDenoiser):
            raise ValueError("new_cache: the U-Net denoiser has no incremental mode (it is not causal)")
        return self.denoiser.new_cache(slow, timesteps)

    def encode_window(
        self, images: torch.Tensor | None, proprio: torch.Tensor, wrench: torch.Tensor
    ) -> tuple[SlowContext, torch.Tensor | None]:
        """Both encoders on a dataset window: wrench (B, horizon, 6) one row per chunk row, lagging
        it by `fast_lag_steps`; rows lag .. lag + h_o - 1 are the observed steps that a model
        without SSL takes as slow input."""
        lag, h_o = self.fast_lag_steps, self.n_obs_steps
        slow = self.encode_slow(
            images, proprio, wrench[:, lag : lag + h_o] if self.slow_force_proj is not None else None
        )
        return slow, self.encode_fast(wrench)

    def forward(
        self,
        images: torch.Tensor | None,
        proprio: torch.Tensor,
        wrench: torch.Tensor,
        noisy: torch.Tensor,
        k: torch.Tensor,
    ) -> torch.Tensor:
        """Training call on whole chunks (what DDP wraps)."""
        return self.denoise(noisy, k, *self.encode_window(images, proprio, wrench))

    def param_groups(self) -> tuple[list[nn.Parameter], list[nn.Parameter]]:
        """(vision encoder parameters, everything else): the vision encoder trains with a lower LR."""
        vision = list(self.vision.parameters()) if self.vision is not None else []
        ids = {id(p) for p in vision}
        return vision, [p for p in self.parameters() if id(p) not in ids]

    def memory_layout(self) -> dict[str, slice]:
        """Where each kind of token sits along the last axis of recorded cross-attention weights
        (B, heads, horizon, 1 + S + [horizon]): time, image, proprio, force (slow or fast)."""
        h_o, at = self.n_obs_steps, 1
        layout = {"time": slice(0, 1)}
        for name, present in (
            ("image", self.vision is not None),
            ("proprio", True),
            ("force", self.slow_force_proj is not None),
        ):
            if present:
                layout[name] = slice(at, at + h_o)
                at += h_o
        if self.uses_fast:
            layout["force"] = slice(at, at + self.horizon)
        return layout

    def attention_modules(self) -> list[Attention]:
        """Cross-attention modules, first layer first (`denoise(..., record=)` keeps their weights)."""
        if isinstance(self.denoiser, CausalTransformerDenoiser):
            return [blk.cross_attn for blk in self.denoiser.blocks]
        return []
