import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from ddp_worker import grads_for_global_batch
from safetensors.torch import load_file
from synthetic import train_argv


@pytest.mark.parametrize(
    "variant",
    [pytest.param(v, marks=pytest.mark.slow) for v in ("implicitrdp", "no_ssl", "dp")],  # two processes each
)
def test_two_process_gloo_gradients_equal_single_process(tiny_dataset, tiny_overrides, tmp_path, variant) -> None:
    tiny_overrides["train"]["batch_size"] = 8
    worker = Path(__file__).with_name("ddp_worker.py")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(Path(__file__).parents[2])}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc-per-node",
        "2",
        str(worker),
        str(tiny_dataset),
        str(tmp_path),
        json.dumps(tiny_overrides),
        variant,
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    g0, g1 = load_file(str(tmp_path / "grads_rank0.safetensors")), load_file(str(tmp_path / "grads_rank1.safetensors"))
    single = grads_for_global_batch(str(tiny_dataset), str(tmp_path / "single"), tiny_overrides, variant)
    assert g0.keys() == g1.keys() == single.keys() and len(single) > 20
    for name, grad in single.items():
        assert torch.equal(g0[name], g1[name]), name  # all-reduced: every rank holds the same gradient
        torch.testing.assert_close(g0[name], grad, rtol=1e-4, atol=1e-6, msg=name)
    assert max(float(g.abs().max()) for g in single.values()) > 1e-4  # gradients are not trivially zero


@pytest.mark.slow
def test_torchrun_irdp_train_two_processes(tiny_dataset, tiny_overrides, tmp_path) -> None:
    """The whole loop under torchrun: both ranks step, rank 0 validates and writes checkpoints."""
    tiny_overrides["train"].update({"val_every": 2, "workers": 1})
    args = train_argv(tiny_dataset, tmp_path / "run", tiny_overrides, "--max-steps", "4")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc-per-node",
        "2",
        "-m",
        "irdp_model.train",
        *args,
    ]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [json.loads(r) for r in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "val_loss" in r] == [2, 4]
    meta = json.loads((tmp_path / "run" / "last" / "train_state.json").read_text())
    assert meta["step"] == 4 and meta["world_size"] == 2
