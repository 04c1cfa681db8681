"""Two "nodes" on this machine: two torchrun agents (--nnodes 2 --nproc-per-node 1) meeting at a
c10d rendezvous on 127.0.0.1, running irdp-train itself. Their model must equal one process
stepping on the whole (doubled) batch with the same noise, as docs/scale.md promises for SLURM."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from synthetic import train_argv

# Two optimiser steps, each compared. From the third step on this tiny model amplifies float32
# rounding: one process taking the same batch as two accumulated halves (no DDP at all) departs
# from the one-pass batch by 3.8e-5 in the vision weights at step 3, exactly as far as the two
# nodes do, so later steps would test rounding, not DDP.
STEPS = 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _single_process_reference(data: Path, out: Path, overrides: dict, world: int) -> list[tuple[dict, dict]]:
    """irdp-train's step on the whole global batch in one process, the noise each rank drew put
    side by side (rank r draws from seed*7919 + r, see policy_run). Per step from 0 (the initial
    model): the model/ and ema/ weights, and each model weight's gradient RMS (AdamW's sqrt(v))."""
    from irdp_model.config import resolve_config
    from irdp_model.policy_train import diffusion_loss, policy_run
    from irdp_model.train_loop import ema_update, lr_factor
    from irdp_model.windows import WindowBatchSampler, collate

    cfg = resolve_config("default", None, overrides, "implicitrdp")
    run = policy_run(data, out, cfg)
    tc = cfg.train
    assert run.world == 1

    def weights() -> dict[str, torch.Tensor]:
        return {
            **{f"model/{n}": p.detach().clone() for n, p in run.model.state_dict().items()},
            **{f"ema/{n}": p.detach().clone() for n, p in run.ema.state_dict().items()},
        }

    names = {id(p): n for n, p in run.model.named_parameters()}

    def grad_rms() -> dict[str, torch.Tensor]:
        return {f"model/{names[id(p)]}": st["exp_avg_sq"].sqrt() for p, st in run.optimizer.state.items()}

    history = [(weights(), {})]
    gens = [torch.Generator().manual_seed(tc.seed * 7919 + r) for r in range(world)]
    batches = iter(WindowBatchSampler(len(run.train_set), tc.batch_size, tc.seed))
    for step in range(STEPS):
        batch = collate([run.train_set[i] for i in next(batches)])
        per_rank = (tc.batch_size // world, *batch["action"].shape[1:])
        eps, k = [], []
        for g in gens:  # the order _train_step draws in: eps, then k
            eps.append(torch.randn(per_rank, generator=g))
            k.append(torch.randint(0, cfg.diffusion.train_steps, (per_rank[0],), generator=g))
        for group in run.optimizer.param_groups:
            group["lr"] = group["base_lr"] * lr_factor(step, tc.warmup_steps, tc.max_steps)
        loss = diffusion_loss(run.model, run.normalizer, run.schedule, batch, torch.cat(eps), torch.cat(k))
        run.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(run.model.parameters(), tc.grad_clip if tc.grad_clip > 0 else float("inf"))
        run.optimizer.step()
        ema_update(run.ema, run.model, step, tc.ema_decay)
        history.append((weights(), grad_rms()))
    return history


@pytest.mark.slow  # ~46 s here (four interpreters importing torch on a loaded 2-core machine)
def test_two_node_torchrun_trains_as_one_process_with_the_doubled_batch(tiny_dataset, tiny_overrides, tmp_path) -> None:
    tiny_overrides["train"].update({"batch_size": 8, "max_steps": STEPS, "ckpt_every": 1})
    run_dir = tmp_path / "run"
    args = train_argv(tiny_dataset, run_dir, tiny_overrides, "--max-steps", str(STEPS))
    endpoint, rdzv_id = f"127.0.0.1:{_free_port()}", f"irdp-test-{uuid.uuid4().hex[:8]}"
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "PYTHONPATH": str(Path(__file__).parents[2]),
        "GLOO_SOCKET_IFNAME": "lo",
    }
    nodes = []
    for node in (0, 1):  # node 0 hosts the rendezvous store, as the first node of a SLURM job does
        cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "2", "--nproc-per-node", "1"]
        cmd += ["--rdzv-backend", "c10d", "--rdzv-endpoint", endpoint, "--rdzv-id", rdzv_id]
        cmd += ["--rdzv-conf", f"is_host={int(node == 0)}", "--max-restarts", "0", "-m", "irdp_model.train", *args]
        nodes.append(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    try:
        outputs = [p.communicate(timeout=300) for p in nodes]
    finally:
        for p in nodes:
            if p.poll() is None:
                p.kill()
                p.wait()
    for p, (_, err) in zip(nodes, outputs):
        assert p.returncode == 0, err[-3000:]
    meta = json.loads((run_dir / "last" / "train_state.json").read_text())
    assert meta["step"] == STEPS and meta["world_size"] == 2
    history = _single_process_reference(tiny_dataset, tmp_path / "single", tiny_overrides, world=2)
    for step in range(1, STEPS + 1):
        trained = load_file(str(run_dir / f"step_{step:07d}" / "train_state.safetensors"))
        single, rms = history[step]
        assert len(single) > 40 and set(single) <= set(trained)
        for name, value in single.items():
            got, want = trained[name], value
            # AdamW turns the rounding noise of a gradient that is zero in exact arithmetic (an
            # attention key's bias: softmax ignores it) into lr-sized steps; those elements are
            # left out (their gradient RMS is at the float32 noise floor, < 1e-9).
            rms_m = rms.get(name if name.startswith("model/") else "model/" + name[4:])
            if rms_m is not None:
                keep = rms_m > 1e-9
                got, want = got[keep], want[keep]
            torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6, msg=f"step {step}: {name}")
    initial, final = history[0][0], history[-1][0]
    # The weights moved: the comparison is not between two untouched initialisations.
    assert max(float((final[n] - initial[n]).abs().max()) for n in final if n.startswith("model/")) > 1e-4
