"""Cheaper denoiser weights for inference only: int8, fp16 or int4 linear layers (`InferenceConfig.fast_path`).

    policy_fast = convert_policy(policy, "int4")   # a copy; `policy` keeps its fp32 weights

Why: the paper-size fast step (1 row, 8 DDIM steps, 7 layers) reads ~1.9 GB of fp32 linear
weights per step and is memory-bandwidth bound on a CPU, so fewer weight bytes is what makes it
faster. Kinds (speed and accuracy measured in docs/evaluation.md):
  int8  per-output-channel symmetric int8 weights, the activation quantised per call per tensor
        (fbgemm/x86 `quantized.linear_dynamic`): a quarter of the bytes
  fp16  fp16 weights, fp32 activations (fbgemm `linear_dynamic_fp16`): half the bytes, rounding
        ~1e-4 relative
  int4  4-bit weights in groups of INT4_GROUP inputs (scale and offset each), activations int8
        per group, through irdp_model/int4_kernel.py (an AVX2 kernel compiled on first use): an
        eighth of the bytes plus 1/16 for the scales; the fastest, and the least accurate. Layers
        whose in_features the group does not divide (the action input) stay fp32.
Not offered, measured slower or no faster (`benchmarks/inference.py --kernels`): bf16 (this CPU
has no avx512_bf16/AMX), torch's weight-only `_weight_int8pack_mm` and CPU int4
`_weight_int4pack_mm_for_cpu` (slower than fbgemm int8 for one row on AVX2).

How: every `nn.Linear` of the denoiser gets a `PackedWeight` in place of its weight, a tensor
that holds the packed kernel weights (the bias packed with them) and turns `F.linear(x, weight,
bias)` into the packed kernel. The denoiser's hot layers call `F.linear` on `_parameters[...]`
directly (irdp_model/model.py), so swapping the weight object is the one change that reaches
them, and the model code stays one code path for fp32 and the fast path. Any other op on a
`PackedWeight` raises. The GRU and the vision encoder stay fp32: the GRU reads ~14 MB per fast
step (paper size, <1% of the denoiser) and the ResNet runs once per chunk.

int4 also sets `DecoderBlock.fused` on every decoder layer whose 7 linear layers it packed: the
incremental step of one sequence (the runner's fast step, eval) then runs the whole layer (layer
norms, self-attention over the KV cache, cross-attention over the chunk's memory, GELU MLP,
residuals) as one C call (`int4_kernel.Int4Block`) instead of ~25 torch ops, whose per-call
overhead was ~40% of the int4 step (paper size). Other calls (batches, one-shot denoising, training)
take the torch ops on the same packed weights. The two agree to float rounding (tested), which the
int8 activation rounding can turn into a flipped code: measured on the box_flip checkpoint, fused vs
torch ops 0.07 mm p50 / 0.37 mm max of executed target, the size a float32 layer norm of another op
order alone causes (0.04 / 0.41 mm), against int4's 1.0 / 3.9 mm from fp32 (docs/evaluation.md).
"""

from __future__ import annotations

import copy
import warnings

import torch
from torch import nn

from irdp_data.errors import ConfigError
from irdp_model.inference_config import FAST_PATHS, FastPath
from irdp_model.int4_kernel import Int4Block, Int4Weight
from irdp_model.model import DecoderBlock

__all__ = ["FAST_PATHS", "FastPath", "PackedWeight", "convert_policy", "convert_module"]

# inputs per int4 scale/offset (64: ~10% slower in the kernel chain, no gain on the box_flip checkpoint)
INT4_GROUP = 128

_LINEAR = torch._C._nn.linear  # what F.linear is


def _int8_kernel(x: torch.Tensor, packed: object) -> torch.Tensor:
    return torch.ops.quantized.linear_dynamic(x, packed, True)  # reduce_range: fbgemm's AVX2 int16 accumulation


def _int4_kernel(x: torch.Tensor, packed: Int4Weight) -> torch.Tensor:
    return packed(x)  # the bias is packed in


def packable(linear: nn.Linear, kind: str) -> bool:
    """int4 packs layers whose in_features is a multiple of its group (the others, e.g. the 10-wide action input, stay fp32)."""
    return kind != "int4" or linear.in_features % INT4_GROUP == 0


class PackedWeight(torch.Tensor):
    """An nn.Linear weight packed for a CPU kernel; `F.linear(x, w, bias)` with the packed bias only."""

    packed: object
    kind: str
    bias_ref: torch.Tensor | None
    out_features: int

    @staticmethod
    def __new__(cls, weight: torch.Tensor, bias: torch.Tensor | None, kind: str) -> PackedWeight:
        self = torch.Tensor._make_subclass(cls, torch.empty(0, dtype=weight.dtype), False)  # holds no fp32 data
        w, b = weight.detach().float().contiguous(), None if bias is None else bias.detach().float().contiguous()
        if kind == "int8":
            scale = (w.abs().amax(dim=1) / 127.0).clamp_min(1e-12).double()  # symmetric, per output channel
            with (
                warnings.catch_warnings()
            ):  # torch 2.13 marks the quantized tensor type deprecated; the fbgemm kernel still takes it
                warnings.simplefilter("ignore", UserWarning)
                q = torch.quantize_per_channel(w, scale, torch.zeros(w.shape[0], dtype=torch.long), 0, torch.qint8)
            self.packed = torch.ops.quantized.linear_prepack(q, b)
        elif kind == "fp16":
            self.packed = torch.ops.quantized.linear_prepack_fp16(w, b)
        elif kind == "int4":
            self.packed = Int4Weight(w, b, INT4_GROUP)
        else:
            raise ConfigError(f"inference.fast_path: expected one of {FAST_PATHS[1:]} to pack, got {kind!r}")
        self.kind, self.bias_ref, self.out_features = kind, bias, w.shape[0]
        kernels = {"int8": _int8_kernel, "fp16": torch.ops.quantized.linear_dynamic_fp16, "int4": _int4_kernel}
        self.kernel = kernels[kind]
        return self

    @classmethod
    def __torch_function__(cls, func, types, args=(), kwargs=None):
        # the hot path (~400 calls per paper-size fast step): kept to the kernel call and one check
        if func is _LINEAR:
            x, w = args[0], args[1]
            if (args[2] if len(args) > 2 else (kwargs or {}).get("bias")) is not w.bias_ref:
                raise ValueError(
                    "PackedWeight: F.linear called with a bias other than the packed one"
                )  # it is packed with the weight
            if x.dim() == 2 and x.dtype is torch.float32:
                return w.kernel(x, w.packed)
            shape = x.shape  # the kernels take 2-D fp32
            return w.kernel(x.reshape(-1, shape[-1]).float(), w.packed).view(*shape[:-1], w.out_features)
        raise TypeError(
            f"PackedWeight supports only F.linear (inference fast path), got {getattr(func, '__name__', func)}"
        )

    def __repr__(self) -> str:
        return f"PackedWeight({self.kind}, out_features={self.out_features})"


class _Int4Layer:
    """`DecoderBlock.fused` for int4: the incremental step of one sequence as one `Int4Block` call
    (instead of ~25 torch ops on 1-3 rows a layer); reads the block's cache and memory as the torch path does."""

    def __init__(self, block: DecoderBlock) -> None:
        attn, cross = block.self_attn, block.cross_attn
        fc1, act, _, fc2 = block.mlp
        linears = [attn.q, attn.kv, attn.out, cross.q, cross.out, fc1, fc2]
        norms = [(n.weight, n.bias, n.eps) for n in (block.norm1, block.norm2, block.norm3)]
        self.kernel = Int4Block([lin.weight.packed for lin in linears], norms, attn.h, act.approximate == "tanh")

    def __call__(self, x, mem_kv, cross_mask, cache, pos: int) -> torch.Tensor:
        keys, values = mem_kv
        # rows past the first see more memory only when the fast tokens are in it (the mask's causal part)
        causal = cross_mask is not None and not bool(cross_mask[0, -1])
        y = self.kernel(x, pos, cache.buffer, keys, values, causal)
        cache.take(pos, x.shape[0])
        return y


def _fusable(block: DecoderBlock) -> bool:
    """A decoder layer whose 7 linear layers are int4-packed (d_model a multiple of INT4_GROUP) and whose MLP is GELU."""
    attn, cross = block.self_attn, block.cross_attn
    lins = [attn.q, attn.kv, attn.out, cross.q, cross.out, block.mlp[0], block.mlp[3]]
    packed = all(isinstance(lin.weight, PackedWeight) and lin.weight.kind == "int4" for lin in lins)
    return packed and isinstance(block.mlp[1], nn.GELU)


def convert_module(module: nn.Module, kind: str) -> int:
    """Packs the weight of every nn.Linear under `module` in place; returns how many. int4 also gives every
    decoder layer its one-call incremental step (`DecoderBlock.fused`)."""
    n = 0
    for m in module.modules():
        if isinstance(m, nn.Linear) and not isinstance(m.weight, PackedWeight) and packable(m, kind):
            # a plain dict entry, not a Parameter: an inference-only module (no grads, no state_dict round trip)
            m._parameters["weight"] = PackedWeight(m.weight, m.bias, kind)
            n += 1
    if kind == "int4":
        for m in module.modules():
            if isinstance(m, DecoderBlock) and _fusable(m):
                m.fused = _Int4Layer(m)
    return n


def convert_policy(policy, kind: str):
    """A copy of `policy` whose denoiser runs `kind` linear layers ('none': the policy itself)."""
    if kind not in FAST_PATHS:
        raise ConfigError(f"inference.fast_path: expected one of {', '.join(FAST_PATHS)}, got {kind!r}")
    if kind == "none":
        return policy
    if policy.device.type != "cpu":
        raise ConfigError(f"inference.fast_path: {kind} is a CPU path, got a policy on {policy.device}")
    model = copy.copy(policy.model)  # shallow: shares the encoders; the denoiser is a converted deep copy
    model._modules = dict(model._modules)
    model._modules["denoiser"] = copy.deepcopy(policy.model.denoiser)
    convert_module(model._modules["denoiser"], kind)
    fast = copy.copy(policy)  # not Policy(...): its model.to(device) would try to move the packed weights
    fast.model = model
    return fast
