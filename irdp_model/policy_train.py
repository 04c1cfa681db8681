"""The one-stage training of ImplicitRDP, its variants and the DP baseline: diffusion on action chunks.

`policy_stages` is what `irdp-train` runs for architecture "implicitrdp" (irdp_model/methods.py):
one `TrainRun` whose `Stage` draws the training windows (`WindowBatchSampler`, resumable by
step), noise and diffusion steps from the run's generator, and trains the network on the
diffusion objective (`diffusion_loss`), validated on held-out episodes (`validate`). RDP's
second stage reuses `policy_stage` (irdp_model/rdp_train.py).
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from irdp_model.train_loop import (
    Stage,
    TrainRun,
    adamw,
    ignore_sigint,
    model_inputs,
    setup_distributed,
    to_device,
    training_data,
)

__all__ = ["policy_stages", "policy_run", "policy_stage", "diffusion_loss", "validate", "train_loader", "write_policy"]


def diffusion_loss(net: Any, normalizer: Any, schedule: Any, batch: dict[str, Any], eps: Any, k: Any) -> Any:
    """MSE between the network output and the target of its parameterisation, all a_aug dims."""
    images, proprio, wrench, action = model_inputs(batch, normalizer)
    noisy = schedule.add_noise(action, eps, k)
    out = net(images, proprio, wrench, noisy, k)
    return ((out - schedule.target(action, eps, k)) ** 2).mean()


def policy_run(data: str | Path, out: str | Path, cfg: Any) -> TrainRun:
    """Dataset split, normaliser, model, EMA copy, AdamW (two LR groups), DDP wrapper."""
    import torch

    from irdp_model.diffusion import NoiseSchedule
    from irdp_model.policies import build_model

    tc = cfg.train
    rank, world, device = setup_distributed(tc.device)
    if tc.threads > 0:
        torch.set_num_threads(tc.threads)
    train_set, val_set, normalizer, ingest_config = training_data(data, cfg, rank)
    torch.manual_seed(tc.seed)
    model = build_model(cfg).to(device)
    ema = copy.deepcopy(model).eval().requires_grad_(False)
    optimizer = adamw(tc, model)
    net = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    noise_gen = torch.Generator(device="cpu").manual_seed(tc.seed * 7919 + rank)
    schedule = NoiseSchedule(cfg.diffusion)
    run = TrainRun(
        cfg,
        Path(out),
        rank,
        world,
        device,
        model,
        net,
        ema,
        optimizer,
        normalizer,
        schedule,
        noise_gen,
        train_set,
        val_set,
    )
    run.stage, run.ingest_config = policy_stage(cfg), ingest_config
    return run


def policy_stages(data: str | Path, out: str | Path, cfg: Any) -> Iterator[TrainRun]:
    """The stages for `run_stages`: this method has one."""
    yield policy_run(data, out, cfg)


def policy_stage(cfg: Any) -> Stage:
    """The diffusion policy on action chunks (train.* settings)."""
    tc = cfg.train
    return Stage(
        tc.max_steps,
        tc.warmup_steps,
        tc.batch_size,
        batches=lambda run: iter(train_loader(run)),
        loss=_policy_loss,
        validate=validate,
        write_policy=write_policy,
        trained=lambda run: (run.model, run.ema),
        ckpt_every=tc.ckpt_every,
    )


def write_policy(run: TrainRun, path: Path) -> None:
    """The Policy files of the EMA weights (what `Policy.load` reads) into `path`."""
    from irdp_model.policies import policy_class

    policy = policy_class(run.cfg.architecture)(run.cfg, run.ema, run.normalizer, run.device, step=run.step)
    # the dataset's ingest configuration travels with the policy: irdp_data.live builds the same rows from it
    policy.save(path, {"ingest_config": run.ingest_config} if run.ingest_config is not None else None)


def train_loader(run: TrainRun) -> Any:
    """Batches from run.step on: the sampler's order is a function of (seed, step), so a resumed run sees the same."""
    import torch

    from irdp_model.windows import WindowBatchSampler, collate

    tc = run.cfg.train
    sampler = WindowBatchSampler(len(run.train_set), tc.batch_size, tc.seed, run.step, run.rank, run.world)
    return torch.utils.data.DataLoader(
        run.train_set,
        batch_sampler=sampler,
        num_workers=tc.workers,
        collate_fn=collate,
        persistent_workers=tc.workers > 0,
        prefetch_factor=4 if tc.workers > 0 else None,
        worker_init_fn=ignore_sigint if tc.workers > 0 else None,
        generator=torch.Generator(),  # keeps the loader from drawing on the global RNG (bit-exact resume)
    )


def _policy_loss(run: TrainRun, batch: dict[str, Any]) -> tuple[Any, dict[str, float]]:
    import torch

    batch = to_device(batch, run.device)
    b = batch["action"].shape[0]
    eps = torch.randn(batch["action"].shape, generator=run.noise_gen).to(run.device)
    k = torch.randint(0, run.cfg.diffusion.train_steps, (b,), generator=run.noise_gen).to(run.device)
    return diffusion_loss(run.net, run.normalizer, run.schedule, batch, eps, k), {}


def validate(run: TrainRun) -> dict[str, float]:
    """EMA model on held-out episodes: diffusion loss (fixed noise) and DDIM action error."""
    import torch

    from irdp_model.diffusion import ddim_sample
    from irdp_model.windows import action_layout, collate

    if run.val_set is None:
        return {}
    gen = torch.Generator().manual_seed(12345)
    tc, lay = run.cfg.train, action_layout(run.cfg.window)
    n = min(len(run.val_set), tc.val_batches * tc.batch_size)
    idx = torch.randperm(len(run.val_set), generator=gen)[:n].tolist()
    losses, pos_err, rot_err = [], [], []
    with torch.no_grad():
        for i in range(0, n, tc.batch_size):
            batch = to_device(collate([run.val_set[j] for j in idx[i : i + tc.batch_size]]), run.device)
            eps = torch.randn(batch["action"].shape, generator=gen).to(run.device)
            k = torch.randint(0, run.cfg.diffusion.train_steps, (eps.shape[0],), generator=gen).to(run.device)
            losses.append(float(diffusion_loss(run.ema, run.normalizer, run.schedule, batch, eps, k)))
            images, proprio, wrench, _ = model_inputs(batch, run.normalizer)
            slow, fast = run.ema.encode_window(images, proprio, wrench)
            noise = torch.randn(batch["action"].shape, generator=gen).to(run.device)
            pred = run.normalizer.unnormalize(
                "action",
                ddim_sample(
                    lambda x, kk, slow=slow, fast=fast: run.ema.denoise(x, kk, slow, fast), noise, run.schedule
                ),
            )
            err = (pred - batch["action"])[..., lay["pose"]]
            pos_err.append(float(err[..., :3].norm(dim=-1).mean()))
            rot_err.append(float(err[..., 3:].abs().mean()))
    return {
        "val_loss": sum(losses) / len(losses),
        "val_pos_err_mm": 1000 * sum(pos_err) / len(pos_err),
        "val_rot_err": sum(rot_err) / len(rot_err),
    }
