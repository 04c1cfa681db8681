"""One DDP rank for test_ddp.py (run by torchrun): one backward on this rank's share of a fixed
global batch through irdp-train's own set-up (`policy_run`), gradients written for comparison."""

from __future__ import annotations

import json
import os
import sys

import torch
from safetensors.torch import save_file


def grads_for_global_batch(data: str, out: str, overrides: dict, variant: str) -> dict[str, torch.Tensor]:
    from irdp_model.config import resolve_config
    from irdp_model.policy_train import diffusion_loss, policy_run
    from irdp_model.windows import WindowBatchSampler, collate

    torch.set_num_threads(1)
    cfg = resolve_config("default", None, overrides, variant)
    run = policy_run(data, out, cfg)
    tc = cfg.train
    batch_idx = next(iter(WindowBatchSampler(len(run.train_set), tc.batch_size, tc.seed, 0, run.rank, run.world)))
    batch = collate([run.train_set[i] for i in batch_idx])
    g = torch.Generator().manual_seed(99)
    a = batch["action"].shape[1:]
    eps_all = torch.randn((tc.batch_size, *a), generator=g)
    k_all = torch.randint(0, cfg.diffusion.train_steps, (tc.batch_size,), generator=g)
    per = tc.batch_size // run.world
    sl = slice(run.rank * per, (run.rank + 1) * per)
    loss = diffusion_loss(run.net, run.normalizer, run.schedule, batch, eps_all[sl], k_all[sl])
    loss.backward()
    unused = [n for n, p in run.model.named_parameters() if p.grad is None]
    if unused:  # DDP would stall on these
        raise AssertionError(f"parameters without gradient: {unused}")
    return {n: p.grad.detach().clone() for n, p in run.model.named_parameters()}


if __name__ == "__main__":
    data, out, overrides, variant = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), sys.argv[4]
    grads = grads_for_global_batch(data, out, overrides, variant)
    save_file(grads, os.path.join(out, f"grads_rank{os.environ['RANK']}.safetensors"))
    import torch.distributed as dist

    dist.destroy_process_group()
