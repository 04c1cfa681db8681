"""The int4 fast path: the compiled kernel against the exact math of its quantisation, and a converted
policy through ConsistentRunner against fp32."""

from __future__ import annotations

import copy
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from irdp_data.errors import ConfigError
from irdp_model.fast_path import INT4_GROUP, PackedWeight, convert_policy
from irdp_model.inference import InferenceConfig, make_runner
from irdp_model.int4_kernel import Int4Weight

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "eval"))
from tiny_policies import random_rows, tiny_policy  # noqa: E402

# the kernel needs AVX2 and a C compiler (x86-64 CI runners have both); elsewhere int4 is a ConfigError
needs_kernel = pytest.mark.skipif(
    torch.backends.cpu.get_cpu_capability() not in ("AVX2", "AVX512") or not shutil.which(os.environ.get("CC", "cc")),
    reason="the int4 kernel needs an AVX2 CPU and a C compiler",
)


def _activation_bound(w: Int4Weight, x: torch.Tensor) -> torch.Tensor:
    """|kernel - x @ dequantized^T| <= sum_k |w_deq - low| * x_scale / 2: the kernel rounds each input
    to int8 per group (step x_scale = absmax / 127) and multiplies it by the codes' part (scale * q)
    only; the offset term uses the exact fp32 sum of the inputs."""
    n, k, g = w.out_features, w.in_features, w.group
    coded = (w.dequantized().reshape(n, k // g, g) - w.low.float()[..., None]).abs().sum(-1)  # (n, groups)
    x_step = x.reshape(x.shape[0], k // g, g).abs().amax(-1) / 127  # (m, groups)
    return 0.5 * x_step @ coded.T


@needs_kernel
@pytest.mark.parametrize("group", [64, 128, 256])
@pytest.mark.parametrize("m, n, k", [(1, 768, 768), (3, 13, 256), (2, 64, 512)])
def test_int4_kernel_equals_its_quantisation(group: int, m: int, n: int, k: int) -> None:
    if k % group:
        pytest.skip("in_features not a multiple of the group")
    torch.manual_seed(group + m + n)
    weight, bias, x = torch.randn(n, k) * 0.05, torch.randn(n), torch.randn(m, k)
    w = Int4Weight(weight, bias, group)
    deq = w.dequantized()
    # the codes: every weight within half a step of its group's grid (asymmetric min/max, 16 levels, fp16 scales)
    step = w.scale.float().repeat_interleave(group, dim=1)
    assert (deq - weight).abs().le(0.5 * step * (1 + 1e-5) + 1e-7).all()
    assert w.scale.dtype is torch.float16 and w.low.dtype is torch.float16
    assert w.codes.dtype is torch.uint8 and w.codes.shape == (n, k // 2)  # 4 bits a weight
    ref = F.linear(x, deq, bias)
    err = (w(x) - ref).abs()
    assert (err <= _activation_bound(w, x) + 1e-4 * (1 + ref.abs())).all()
    assert err.max() > 0  # the activations were rounded: not a disguised fp32 matmul
    # no bias, 0 rows
    assert torch.allclose(Int4Weight(weight, None, group)(x), w(x) - bias, atol=1e-4)
    assert w(torch.randn(0, k)).shape == (0, n)


@needs_kernel
def test_int4_refuses_widths_off_the_group_and_bad_inputs() -> None:
    with pytest.raises(ConfigError, match="not a multiple of the group"):
        Int4Weight(torch.randn(8, 96), None, 64)
    with pytest.raises(ConfigError, match="not a multiple of the group"):
        Int4Weight(torch.randn(8, 128), None, 96)
    w = Int4Weight(torch.randn(8, 128), None, 64)
    with pytest.raises(ValueError, match=r"expected input \(m, 128\)"):
        w(torch.randn(2, 64))


@needs_kernel
def test_int4_policy_runs_through_consistent_runner_near_fp32() -> None:
    policy = tiny_policy("implicitrdp", model={"d_model": INT4_GROUP})  # widths the group divides
    fast_policy = convert_policy(policy, "int4")
    den = fast_policy.model.denoiser
    assert all(isinstance(b.mlp[0].weight, PackedWeight) and b.mlp[0].weight.kind == "int4" for b in den.blocks)
    assert all(isinstance(b.self_attn.kv.weight, PackedWeight) for b in den.blocks)
    assert type(den.action_in.weight) is torch.nn.Parameter  # in_features = the action width: stays fp32
    assert type(policy.model.denoiser.blocks[0].mlp[0].weight) is torch.nn.Parameter  # the caller keeps fp32

    # one row through a packed layer: the layer's own quantisation bound, as above
    lin = policy.model.denoiser.blocks[0].mlp[0]
    x = torch.randn(1, lin.in_features)
    packed = den.blocks[0].mlp[0]
    y = F.linear(x, packed.weight, packed.bias)
    p = packed.weight.packed
    assert ((y - F.linear(x, p.dequantized(), lin.bias)).abs() <= _activation_bound(p, x) + 1e-4).all()

    ref = make_runner(policy, InferenceConfig(seed=1))
    fast = make_runner(policy, InferenceConfig(seed=1, fast_path="int4"))
    diffs = []
    for row in random_rows(12, seed=2):
        a, b = ref.act(row), fast.act(row)
        assert a.chunk_row == b.chunk_row and a.refreshed == b.refreshed
        diffs.append(np.abs(a.pos_m - b.pos_m).max())
    # measured here 0.8-6.8 mm a step over these 12 steps (the trained box_flip checkpoint: docs/evaluation.md);
    # fp32 is bit-identical with the same seed, so > 0 says the int4 kernel ran
    assert 0 < max(diffs) <= 10e-3


@pytest.mark.skipif(torch.backends.cpu.get_cpu_capability() not in ("AVX2", "AVX512"), reason="needs an AVX2 CPU")
def test_int4_without_a_compiler_is_a_one_line_config_error(tmp_path: Path, monkeypatch) -> None:
    from irdp_model import int4_kernel

    monkeypatch.setattr(int4_kernel, "_lib", None)  # not yet loaded in this process
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # an empty cache: it must compile
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(ConfigError, match="C compiler; .*no-such-cc.* not found"):
        Int4Weight(torch.randn(4, 128), None, 128)
    monkeypatch.setenv("CC", "false")  # a compiler that fails
    with pytest.raises(ConfigError, match="compiling the kernel with false failed"):
        int4_kernel.load_library()
    assert not list((tmp_path / "irdp").glob("*.so"))  # nothing half-written left in the cache


def _block_call(block, x, mem, masks, cache, pos):
    self_mask, cross_mask = masks
    return block.forward(x, 1, mem, self_mask, cross_mask, cache, pos)


@needs_kernel
@pytest.mark.parametrize("gelu", ["none", "tanh"])
@pytest.mark.parametrize("rows, fast", [(1, True), (3, True), (3, False)])
def test_int4_fused_layer_equals_the_torch_ops_on_the_same_weights(gelu: str, rows: int, fast: bool) -> None:
    """DecoderBlock.fused (one C call: norms, attention over the caches, GELU MLP, residuals) against the same
    block's torch ops on the same int4 weights (fused off), both against fp32; rows pos .. pos + rows - 1."""
    from irdp_model.fast_path import convert_module
    from irdp_model.model import DecoderBlock, KVCache, ModelConfig

    torch.manual_seed(rows + 10 * fast)
    d, heads, cap, n_mem, pos = 256, 4, 16, 5, 6
    block = DecoderBlock(ModelConfig(d_model=d, n_heads=heads)).eval()
    block.mlp[1] = torch.nn.GELU(approximate=gelu)
    for n in (block.norm1, block.norm2, block.norm3):  # not the identity init: the norms' weights must be read
        n.weight.data.uniform_(0.5, 1.5)
        n.bias.data.normal_(0, 0.1)
    fp32 = copy.deepcopy(block)
    convert_module(block, "int4")
    assert block.fused is not None
    dk = d // heads
    mem_len = n_mem + (pos + rows if fast else 0)
    memory = torch.randn(2, 1, heads, n_mem + cap, dk)
    mem = (memory[0, :, :, :mem_len], memory[1, :, :, :mem_len])  # views with the memory's strides, as the cache's
    masks = (None, None)
    if rows > 1:  # the incremental masks (model.py _cached_memory)
        self_mask = torch.ones(rows, pos + rows, dtype=torch.bool).tril(diagonal=pos)
        visible = torch.ones(rows, n_mem, dtype=torch.bool)
        masks = (self_mask, torch.cat([visible, self_mask], dim=1) if fast else visible)
    x = torch.randn(rows, d)
    prefix = torch.randn(2, 1, heads, cap, dk)
    outs, caches = [], []
    for blk, fused in ((block, True), (block, False), (fp32, False)):
        cache = KVCache(prefix.clone())
        cache.length = pos
        saved, blk.fused = blk.fused, blk.fused if fused else None
        with torch.inference_mode():
            outs.append(_block_call(blk, x, mem, masks, cache, pos))
        blk.fused = saved
        assert cache.length == pos + rows
        caches.append(cache.buffer)
    fused_out, torch_out, ref = outs
    err_fused, err_int4 = (fused_out - torch_out).abs().max(), (torch_out - ref).abs().max()
    # float rounding (norms, softmax, erf) can flip an int8 activation rounding: far below int4's own error
    assert err_fused <= 0.02 * err_int4, (err_fused, err_int4)
    assert torch.allclose(caches[0], caches[1], atol=1e-5 * (1 + caches[1].abs().max()))  # the new rows' K/V, written
    assert torch.equal(caches[0][:, :, :, :pos], prefix[:, :, :, :pos])  # earlier rows untouched
    assert torch.equal(caches[0][:, :, :, pos + rows :], prefix[:, :, :, pos + rows :])  # and none past the rows


@needs_kernel
def test_int4_fused_layers_through_the_runner_match_the_torch_ops() -> None:
    policy = tiny_policy("implicitrdp", model={"d_model": INT4_GROUP})
    fused = make_runner(policy, InferenceConfig(seed=1, fast_path="int4"))
    plain = make_runner(policy, InferenceConfig(seed=1, fast_path="int4"))
    assert all(b.fused is not None for b in fused.policy.model.denoiser.blocks)
    for b in plain.policy.model.denoiser.blocks:
        b.fused = None
    ref = make_runner(policy, InferenceConfig(seed=1))
    d_fused, d_int4 = [], []
    for row in random_rows(12, seed=2):
        a, b, c = fused.act(row), plain.act(row), ref.act(row)
        d_fused.append(np.abs(a.pos_m - b.pos_m).max())
        d_int4.append(np.abs(b.pos_m - c.pos_m).max())
    # measured here: fused vs torch ops <= 2.1e-5 m, int4 vs fp32 7.7e-3 m
    assert max(d_fused) <= 0.02 * max(d_int4)


@needs_kernel
def test_int4_fused_layer_refuses_a_cache_it_cannot_write() -> None:
    from irdp_model.int4_kernel import Int4Block

    d = 128
    ws = [
        Int4Weight(torch.randn(n, k), None, 128)
        for n, k in [(d, d), (2 * d, d), (d, d), (d, d), (d, d), (4 * d, d), (d, 4 * d)]
    ]
    block = Int4Block(ws, [(torch.ones(d), torch.zeros(d), 1e-5)] * 3, heads=4)
    mem = torch.randn(2, 1, 4, 8, 32)
    with pytest.raises(ValueError, match="cannot take rows 15 .. 16"):
        block(torch.randn(2, d), 15, torch.zeros(2, 1, 4, 16, 32), mem[0], mem[1], False)
    with pytest.raises(ValueError, match="expected 7 linear layers"):
        Int4Block(ws[:6], [(torch.ones(d), torch.zeros(d), 1e-5)] * 3, heads=4)
    with pytest.raises(ValueError, match=r"expected \(out, in\)"):
        Int4Block([ws[1], *ws[1:]], [(torch.ones(d), torch.zeros(d), 1e-5)] * 3, heads=4)
