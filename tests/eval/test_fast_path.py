"""The inference fast path (int8 / fp16 / int4 denoiser weights): selected by the flag, close to fp32, leaves the policy alone."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from tiny_policies import random_rows, tiny_policy

from irdp_data.errors import ConfigError
from irdp_model.fast_path import PackedWeight, convert_policy
from irdp_model.inference import InferenceConfig, make_runner
from pipelines.evaluate import EvalConfig, evaluate, main

# Executed-target tolerance against fp32 on the tiny policy over 12 steps (2 chunks), in metres.
# Measured there: int8 0.7 mm, fp16 0.03 mm; the trained box_flip checkpoint: docs/evaluation.md.
TOLERANCE_M = {"int8": 3e-3, "fp16": 2e-4}


@pytest.mark.parametrize("kind", ["int8", "fp16"])
def test_fast_path_runs_is_selected_by_the_flag_and_stays_near_fp32(kind: str) -> None:
    policy = tiny_policy("implicitrdp")
    ref = make_runner(policy, InferenceConfig(seed=1))
    fast = make_runner(policy, InferenceConfig(seed=1, fast_path=kind))
    den = fast.policy.model.denoiser
    assert isinstance(den.head.weight, PackedWeight) and den.head.weight.kind == kind
    assert all(isinstance(b.mlp[0].weight, PackedWeight) for b in den.blocks)
    assert type(policy.model.denoiser.head.weight) is torch.nn.Parameter  # the caller's policy keeps fp32
    assert ref.policy is policy and fast.policy.model.vision is policy.model.vision  # encoders shared, not copied
    diffs = []
    for row in random_rows(12, seed=2):
        a, b = ref.act(row), fast.act(row)
        assert a.chunk_row == b.chunk_row and a.refreshed == b.refreshed
        diffs.append(np.abs(a.pos_m - b.pos_m).max())
    assert max(diffs) <= TOLERANCE_M[kind]
    assert max(diffs) > 0  # the packed kernels ran: fp32 would be bit-identical with the same seed


def test_packed_weight_is_linear_only_and_bad_kinds_are_refused() -> None:
    lin = torch.nn.Linear(8, 4)
    w = PackedWeight(lin.weight, lin.bias, "int8")
    x = torch.randn(3, 2, 8)
    y = torch.nn.functional.linear(x, w, lin.bias)
    assert y.shape == (3, 2, 4) and torch.allclose(y, lin(x), atol=0.05)
    with pytest.raises(TypeError, match="only F.linear"):
        w.sum()
    with pytest.raises(ValueError, match="bias other than the packed one"):
        torch.nn.functional.linear(x, w, None)
    with pytest.raises(ConfigError, match="inference.fast_path"):
        InferenceConfig(fast_path="bf16")
    with pytest.raises(ConfigError, match="inference.fast_path"):
        convert_policy(tiny_policy("implicitrdp"), "int2")


def test_irdp_eval_fast_path_flag(tmp_path: Path, tiny_checkpoint: Path, capsys) -> None:
    cfg = EvalConfig(
        task="box_flip",
        trials=1,
        seed_base=500,
        camera_size=(32, 32),
        max_seconds=0.3,
        plots=False,
        inference=InferenceConfig(fast_path="int8"),
    )
    evaluate(tiny_checkpoint, cfg, tmp_path / "e", progress=False)
    assert json.loads((tmp_path / "e" / "results.json").read_text())["fast_path"] == "int8"
    rc = main(
        [
            "--server",
            "tcp://127.0.0.1:1",
            "--task",
            "box_flip",
            "--fast-path",
            "fp16",
            "--out",
            str(tmp_path / "s"),
            "--no-progress",
        ]
    )
    assert rc == 2 and "--fast-path: not with --server" in capsys.readouterr().err


def test_the_clis_check_the_kind_through_inference_config(tmp_path: Path, tiny_checkpoint: Path, capsys) -> None:
    from irdp_model import serve

    # through --set: a bad --fast-path is refused by argparse's choices already
    argv = ["--checkpoint", str(tiny_checkpoint), "--set", "inference.fast_path=int3"]
    assert serve.main([*argv, "--port", "0"]) == 2  # refused before the server binds
    assert "InferenceConfig.fast_path: expected one of ['none', 'int8', 'fp16', 'int4'], got 'int3'" in (
        capsys.readouterr().err
    )
    assert main([*argv, "--task", "box_flip", "--trials", "1", "--out", str(tmp_path / "e"), "--no-progress"]) == 2
    assert "InferenceConfig.fast_path: expected one of ['none', 'int8', 'fp16', 'int4'], got 'int3'" in (
        capsys.readouterr().err
    )
