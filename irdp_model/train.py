"""irdp-train: train ImplicitRDP (or a variant / the DP baseline) on an irdp Zarr dataset.

  irdp-train --data flip.zarr --out runs/flip                    # CPU-sized default preset
  irdp-train --preset paper --data flip.zarr --out runs/paper    # the paper's model size
  irdp-train --preset paper --print-config > paper.yaml        # the whole resolved configuration
  irdp-train --config paper.yaml --data flip.zarr --out runs/paper   # the same run, from the file
  irdp-train --data flip.zarr --out runs/flip --resume           # continues exactly where it stopped
  irdp-train --data flip.zarr --out /tmp/smoke --max-steps 20    # a quick smoke run
  irdp-train --variant dp --data flip.zarr --out runs/flip_dp    # the vision-only DP baseline
  torchrun --nproc-per-node 4 -m irdp_model.train --data ...     # DDP (gloo on CPU, NCCL on GPU)

The run folder gets config.yaml (resolved), metrics.jsonl (one JSON row per log step and per
validation), the same scalars as TensorBoard event files when `tensorboard` is installed
(`pip install 'irdp[tensorboard]'`; a wandb run too with --wandb), last/ (updated at every
validation and at the end) and step_XXXXXXX/ every train.ckpt_every steps. Checkpoints load
with `Policy.load(folder)`.
Configuration: preset -> --variant -> --config FILE -> --set -> the flags below.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from irdp_data.cli_runner import guarded
from irdp_data.errors import ConfigError

__all__ = [
    "main",
    "run",
    "TrainJob",
    "validate",
    "build_parser",
    "config_from_args",
    "model_inputs",
    "diffusion_loss",
    "lr_factor",
    "ema_update",
    "setup_distributed",
    "Stage",
    "run_stages",
]

HELP = "train ImplicitRDP / variants / the DP baseline on an irdp dataset"
# the TrainConfig fields with a flag of their own (any field: --set train.NAME=VALUE)
TRAIN_FLAGS = ("max_steps", "batch_size", "seed", "workers", "device", "episodes", "task", "success_only", "any_task")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="irdp-train", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    from irdp_data.config import add_config_flags, add_config_options
    from irdp_model.presets import preset_names
    from irdp_model.train_config import TrainConfig

    p.add_argument("--data", default=None, help="irdp Zarr dataset (made by irdp-data ingest); required")
    p.add_argument("--out", default=None, help="run folder (config, metrics, checkpoints); required")
    p.add_argument(
        "--preset",
        default="default",
        choices=preset_names(),
        help="base configuration, a file of irdp_model/presets/ (default: the dataclass defaults, CPU-sized)",
    )
    p.add_argument(
        "--variant",
        default=None,
        help="ablation / baseline: implicitrdp, no_ssl, no_ssl_no_vrr, aux_none, aux_force, eps, sample, rot6d, absolute, dp, "
        "rdp (RDP: tokenizer then latent diffusion, in one run; see irdp_model/rdp_train.py)",
    )
    add_config_options(p, "sections window, model, diffusion, train, rdp over the preset; e.g. --set model.d_model=128")
    add_config_flags(p, TrainConfig, TRAIN_FLAGS, section="train", default_note="the preset's")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last (bit for bit on CPU)")
    p.add_argument(
        "--save-every-min",
        type=float,
        default=10.0,
        metavar="MIN",
        help="also save OUT/last every MIN minutes of wall time (default 10; 0: only at validations and "
        "the end); Ctrl-C always saves it before stopping",
    )
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar (logs still go to metrics.jsonl)")
    p.add_argument(
        "--print-config",
        action="store_true",
        help="print the resolved configuration (every field, YAML, a valid --config FILE) and exit; "
        "needs no --data/--out",
    )
    p.add_argument(
        "--wandb",
        default=None,
        metavar="PROJECT",
        help="also log the scalars to this Weights & Biases project (needs `pip install wandb`; its run files go to OUT)",
    )
    return p


@dataclass(frozen=True)
class TrainJob:
    """Where a training reads and writes and how it runs; the model and optimisation are the config."""

    data: Path  # irdp Zarr dataset
    out: Path  # run folder
    resume: bool = False  # continue from OUT/last (and OUT/at/last for RDP)
    save_every_min: float = 10.0  # also save OUT/last every this many minutes of wall time; 0: off
    progress: bool = True  # the tqdm bar
    wandb: str | None = None  # Weights & Biases project, or None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> TrainJob:
        return cls(Path(args.data), Path(args.out), args.resume, args.save_every_min, not args.no_progress, args.wandb)


def config_from_args(args: argparse.Namespace) -> Any:
    """preset -> --variant -> --config -> --set -> the TrainConfig flags given."""
    from irdp_data.config import deep_merge, flag_overrides, set_overrides
    from irdp_model.config import resolve_config

    overrides = deep_merge(set_overrides(args.set), flag_overrides(args))
    return resolve_config(args.preset, args.config, overrides, args.variant)


# --------------------------------------------------------------------------------------------
# Pieces of a training step (small and testable)


def lr_factor(step: int, warmup_steps: int, max_steps: int) -> float:
    """Linear warm-up to 1, then cosine decay to 0 at max_steps."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    progress = (step - warmup_steps) / max(1, max_steps - warmup_steps)
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def ema_update(ema_model: Any, model: Any, step: int, max_decay: float) -> None:
    """EMA with a warm-up of the decay (the first steps track the weights closely)."""
    import torch

    decay = min(max_decay, (1.0 + step) / (10.0 + step))
    with torch.no_grad():
        for e, p in zip(ema_model.parameters(), model.parameters()):
            e.mul_(decay).add_(p.detach(), alpha=1.0 - decay)
        for e, b in zip(ema_model.buffers(), model.buffers()):
            e.copy_(b)


def model_inputs(batch: dict[str, Any], normalizer: Any) -> tuple[Any, Any, Any, Any]:
    """A collated batch -> (images, normalised proprio, wrench, action)."""
    return (
        batch.get("images"),
        normalizer.normalize("proprio", batch["proprio"]),
        normalizer.normalize("wrench", batch["wrench"]),
        normalizer.normalize("action", batch["action"]),
    )


def diffusion_loss(net: Any, normalizer: Any, schedule: Any, batch: dict[str, Any], eps: Any, k: Any) -> Any:
    """MSE between the network output and the target of its parameterisation, all a_aug dims."""
    images, proprio, wrench, action = model_inputs(batch, normalizer)
    noisy = schedule.add_noise(action, eps, k)
    out = net(images, proprio, wrench, noisy, k)
    return ((out - schedule.target(action, eps, k)) ** 2).mean()


def setup_distributed(device_name: str) -> tuple[int, int, Any]:
    """(rank, world size, device); initialises torch.distributed when started by torchrun."""
    import torch

    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if device_name == "auto":
        device_name = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(device_name)
    except RuntimeError:
        raise ConfigError(f"train.device: expected auto, cpu, cuda or cuda:N, got {device_name!r}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"train.device: {device_name!r} asked for, but torch sees no CUDA device")
    if world > 1:
        import torch.distributed as dist

        if device.type == "cuda":
            local = int(os.environ.get("LOCAL_RANK", "0"))
            device = torch.device("cuda", local)
            torch.cuda.set_device(device)
        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return rank, world, device


def _to(batch: dict[str, Any], device: Any) -> dict[str, Any]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


# --------------------------------------------------------------------------------------------
# The run: one loop for every variant; a stage says what differs


@dataclass
class Stage:
    """What one training stage brings to the loop (`_train_stage`, written once for every variant).

    The one-stage variants train `_policy_stage` (the diffusion policy on action chunks); the RDP
    baseline's two stages (tokenizer, latent diffusion) are built in irdp_model/rdp_train.py.
    """

    max_steps: int
    warmup_steps: int  # of the linear warm-up before the cosine decay (`lr_factor`)
    batch_size: int  # samples per step (for samples_per_s)
    batches: Callable[[_Run], Iterator[Any]]  # the training batches from run.step on (made after a resume)
    loss: Callable[[_Run, Any], tuple[Any, dict[str, float]]]  # a batch -> (loss tensor, extra scalars to log)
    validate: Callable[[_Run], dict[str, float]]  # held-out metrics of the EMA weights (rank 0)
    write_policy: Callable[[_Run, Path], None]  # a checkpoint's inference files into a folder
    trained: Callable[[_Run], tuple[Any, Any]]  # the (module, its EMA copy) a step clips, steps and averages
    folder: str = "last"  # its resumable checkpoint, under OUT
    ckpt_every: int = 0  # also OUT/step_XXXXXXX/ every that many steps (0: never)
    name: str | None = None  # a multi-stage run's rows carry {"stage": name}
    desc: str | None = None  # the progress bar's label
    log_offset: int = 0  # TensorBoard / wandb step = log_offset + step (one increasing axis over the stages)


@dataclass
class _Run:
    cfg: Any
    out: Path
    rank: int
    world: int
    device: Any
    model: Any
    net: Any  # the model, or its DDP wrapper
    ema: Any
    optimizer: Any
    normalizer: Any
    schedule: Any
    noise_gen: Any  # the diffusion noise's generator (None: the stage draws its noise from (seed, step))
    train_set: Any
    val_set: Any
    stage: Stage | None = None  # set by the builder: _build (the policy stage) or irdp_model/rdp_train.py
    step: int = 0
    logger: Any = None  # irdp_model.metrics_log.MetricsLogger, set by run_stages()
    ingest_config: dict[str, Any] | None = None  # the dataset's, stored in each checkpoint's config.json


def _datasets(data: str | Path, cfg: Any, rank: int = 0) -> tuple[Any, Any, Any, dict[str, Any] | None]:
    """(training windows, held-out windows or None, normaliser of the training windows, the dataset's
    ingest configuration) for the selected episodes, split by episode with train.seed."""
    from irdp_data.selection import Selection
    from irdp_data.store import open_dataset
    from irdp_model.normalizer import Normalizer
    from irdp_model.windows import WindowDataset, split_episodes, training_episodes

    tc = cfg.train
    chosen = training_episodes(data, Selection(tc.episodes, tc.task, tc.success_only), tc.any_task)
    train_idx, val_idx = split_episodes(len(chosen), cfg.window.val_fraction, tc.seed)
    train_eps, val_eps = [chosen[i] for i in train_idx], [chosen[i] for i in val_idx]
    ds = open_dataset(data)
    n_total = ds.n_episodes
    if rank == 0 and len(chosen) < n_total:
        print(f"{data}: training on {len(chosen)} of {n_total} episodes", flush=True)
    train_set = WindowDataset(data, cfg.window, train_eps, augment=True)
    val_set = WindowDataset(data, cfg.window, val_eps, augment=False) if val_eps else None
    return train_set, val_set, Normalizer(train_set.lowdim_stats()), ds.attrs.get("ingest_config")


def _adamw(tc: Any, module: Any) -> Any:
    """AdamW over `module.param_groups()` (vision, rest): the vision encoder at vision_lr_scale x LR.
    Each group keeps its `base_lr` (what the schedule scales)."""
    import torch

    vision, rest = module.param_groups()
    groups = [{"params": rest, "lr": tc.lr, "base_lr": tc.lr}]
    if vision:
        groups.append({"params": vision, "lr": tc.lr * tc.vision_lr_scale, "base_lr": tc.lr * tc.vision_lr_scale})
    return torch.optim.AdamW(groups, lr=tc.lr, weight_decay=tc.weight_decay, betas=(0.95, 0.999))


def _build(data: str | Path, out: str | Path, cfg: Any) -> _Run:
    """Dataset split, normaliser, model, EMA copy, AdamW (two LR groups), DDP wrapper."""
    import torch

    from irdp_model.diffusion import NoiseSchedule
    from irdp_model.policy import build_model

    tc = cfg.train
    rank, world, device = setup_distributed(tc.device)
    if tc.threads > 0:
        torch.set_num_threads(tc.threads)
    train_set, val_set, normalizer, ingest_config = _datasets(data, cfg, rank)
    torch.manual_seed(tc.seed)
    model = build_model(cfg).to(device)
    ema = copy.deepcopy(model).eval().requires_grad_(False)
    optimizer = _adamw(tc, model)
    net = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    noise_gen = torch.Generator(device="cpu").manual_seed(tc.seed * 7919 + rank)
    return _Run(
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
        NoiseSchedule(cfg.diffusion),
        noise_gen,
        train_set,
        val_set,
        stage=_policy_stage(cfg),
        ingest_config=ingest_config,
    )


def _policy_stage(cfg: Any) -> Stage:
    """The diffusion policy on action chunks: every variant but RDP trains this one stage."""
    tc = cfg.train
    return Stage(
        tc.max_steps,
        tc.warmup_steps,
        tc.batch_size,
        batches=lambda run: iter(_train_loader(run)),
        loss=_policy_loss,
        validate=validate,
        write_policy=_write_policy,
        trained=lambda run: (run.model, run.ema),
        ckpt_every=tc.ckpt_every,
    )


def _rng_state(run: _Run) -> dict[str, Any]:
    import torch

    state = {"torch": torch.get_rng_state()}
    if run.noise_gen is not None:
        state["noise"] = run.noise_gen.get_state()
    return state


def _write_policy(run: _Run, path: Path) -> None:
    """The Policy files of the EMA weights (what `Policy.load` reads) into `path`."""
    from irdp_model.policy import Policy

    policy = Policy(run.cfg, run.ema, run.normalizer, run.device, step=run.step)
    # the dataset's ingest configuration travels with the policy: irdp_data.live builds the same rows from it
    policy.save(path, {"ingest_config": run.ingest_config} if run.ingest_config is not None else None)


def _save(run: _Run, name: str) -> None:
    """The stage's inference files plus the train state into OUT/name (rank 0 only)."""
    from irdp_model.checkpoint import write_checkpoint

    if run.rank != 0:
        return
    meta = {"step": run.step, "world_size": run.world, "normalizer": run.normalizer.to_json()}
    if run.stage.name is not None:
        meta["stage"] = run.stage.name
    write_checkpoint(
        run.out / name,
        lambda path: run.stage.write_policy(run, path),
        run.model,
        run.ema,
        run.optimizer,
        _rng_state(run),
        meta,
    )


def _resume(run: _Run) -> None:
    import torch

    from irdp_model.checkpoint import load_train_state
    from irdp_model.normalizer import Normalizer

    base_lr = [group["base_lr"] for group in run.optimizer.param_groups]
    meta, rng = load_train_state(run.out / run.stage.folder, run.model, run.ema, run.optimizer)
    if meta.get("world_size", 1) != run.world:
        raise ConfigError(f"--resume: checkpoint was written with world size {meta.get('world_size')}, now {run.world}")
    for group, lr in zip(run.optimizer.param_groups, base_lr):
        group.setdefault("base_lr", lr)  # tokenizer checkpoints written before the shared loop lack it
    run.step = int(meta["step"])
    run.normalizer = Normalizer.from_json(meta["normalizer"])
    if "torch" in rng:  # (tokenizer checkpoints written before the shared loop have no RNG state)
        torch.set_rng_state(rng["torch"])
    if run.noise_gen is not None:
        run.noise_gen.set_state(rng["noise"])


def _train_loader(run: _Run) -> Any:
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
        generator=torch.Generator(),  # keeps the loader from drawing on the global RNG (bit-exact resume)
    )


def _policy_loss(run: _Run, batch: dict[str, Any]) -> tuple[Any, dict[str, float]]:
    import torch

    batch = _to(batch, run.device)
    b = batch["action"].shape[0]
    eps = torch.randn(batch["action"].shape, generator=run.noise_gen).to(run.device)
    k = torch.randint(0, run.cfg.diffusion.train_steps, (b,), generator=run.noise_gen).to(run.device)
    return diffusion_loss(run.net, run.normalizer, run.schedule, batch, eps, k), {}


def _train_step(run: _Run, batch: Any) -> dict[str, float]:
    """One optimiser step of the stage: scheduled LR, loss, clipped gradient, AdamW, EMA."""
    import torch

    tc, stage = run.cfg.train, run.stage
    factor = lr_factor(run.step, stage.warmup_steps, stage.max_steps)
    for group in run.optimizer.param_groups:
        group["lr"] = group["base_lr"] * factor
    loss, extra = stage.loss(run, batch)
    run.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    module, ema = stage.trained(run)
    grad_norm = torch.nn.utils.clip_grad_norm_(module.parameters(), tc.grad_clip if tc.grad_clip > 0 else float("inf"))
    run.optimizer.step()
    ema_update(ema, module, run.step, tc.ema_decay)
    run.step += 1
    return {"loss": float(loss.detach()), **extra, "grad_norm": float(grad_norm)}


def validate(run: _Run) -> dict[str, float]:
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
            batch = _to(collate([run.val_set[j] for j in idx[i : i + tc.batch_size]]), run.device)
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


def _log(run: _Run, row: dict[str, Any]) -> None:
    # rank 0 only: the logger is disabled elsewhere
    run.logger.log(run.step, row, stage=run.stage.name, step_offset=run.stage.log_offset)


def run(job: TrainJob, cfg: Any) -> Path:
    """Build the variant's stages and train them (`run_stages`); returns the final checkpoint folder."""
    from irdp_model.metrics_log import require_wandb

    require_wandb(job.wandb)  # before the dataset and model are built
    if cfg.architecture == "rdp":  # the RDP baseline trains in two stages (irdp_model/rdp_train.py)
        from irdp_model.rdp_train import train_rdp

        return train_rdp(job, cfg)
    return run_stages(job, cfg, iter([_build(job.data, job.out, cfg)]), ("last",))


def run_stages(job: TrainJob, cfg: Any, stages: Iterator[_Run], folders: tuple[str, ...]) -> Path:
    """The loop of every variant: each stage in turn (`stages` builds the next one when asked: a
    stage may need the trained one before it) is resumed if --resume finds its checkpoint,
    skipped if that was finished, else trained with periodic logs / validation / checkpoints and
    saved. `folders`: the stages' checkpoints under OUT (a fresh run refuses a folder holding one).
    --resume on a finished run writes nothing."""
    from dataclasses import asdict

    from irdp_data.config import save_config
    from irdp_model.checkpoint import find_checkpoint
    from irdp_model.metrics_log import MetricsLogger

    out = job.out
    if not job.resume and any((out / f).exists() for f in folders):
        raise ConfigError(f"{out}: already holds a run; pass --resume to continue it or choose another --out")
    logger, run = None, None
    try:
        for i, run in enumerate(stages):
            # the first stage must have a checkpoint to resume; a later one may not have started yet
            resumed = job.resume and (i == 0 or find_checkpoint(run.out / run.stage.folder) is not None)
            if resumed:
                _resume(run)
                if run.step >= run.stage.max_steps:
                    continue  # finished before: nothing to train, nothing to write
            if logger is None:  # the first stage that trains sets up the run folder and the logs
                if run.rank == 0:
                    out.mkdir(parents=True, exist_ok=True)
                    save_config(cfg, out / "config.yaml")
                logger = MetricsLogger(
                    out,
                    enabled=run.rank == 0,
                    wandb_project=job.wandb,
                    config=asdict(cfg),
                    resume_step=run.stage.log_offset + run.step if job.resume else None,
                )
                if run.rank == 0:
                    print(logger.where(), flush=True)
            run.logger = logger
            _train_stage(run, job)
    finally:
        if logger is not None:
            logger.close()
    if logger is None and run is not None:
        print(f"{out}: the run is finished (step {run.step} of max_steps {run.stage.max_steps}); nothing to do")
    return out / folders[-1]


def _train_stage(run: _Run, job: TrainJob) -> None:
    """Train one stage to its max_steps, then validate and save; Ctrl-C saves before stopping."""
    from tqdm import tqdm

    stage = run.stage
    batches = stage.batches(run)
    bar = tqdm(
        total=stage.max_steps,
        initial=run.step,
        desc=stage.desc,
        disable=not job.progress or run.rank != 0,
        dynamic_ncols=True,
    )
    steps0 = run.step
    try:
        _loop(run, batches, bar, job.save_every_min * 60.0)
    except KeyboardInterrupt:  # Ctrl-C: keep what was trained, for --resume
        bar.close()
        if run.step > steps0:
            _save(run, stage.folder)
            if run.rank == 0:
                print(
                    f"interrupted at step {run.step}: saved {run.out / stage.folder}; --resume continues from it",
                    file=sys.stderr,
                )
        raise
    bar.close()
    if run.rank == 0:
        _log(run, stage.validate(run))
    _save(run, stage.folder)


def _loop(run: _Run, batches: Iterator[Any], bar: Any, save_every_s: float) -> None:
    tc, stage = run.cfg.train, run.stage
    t0, steps0, saved_at = time.perf_counter(), run.step, time.monotonic()
    while run.step < stage.max_steps:
        row = _train_step(run, next(batches))
        rate = (run.step - steps0) / max(1e-9, time.perf_counter() - t0)
        bar.update(1)
        bar.set_postfix(loss=f"{row['loss']:.4f}", steps_s=f"{rate:.2f}")
        if run.step % tc.log_every == 0:
            lr = run.optimizer.param_groups[0]["lr"]
            _log(run, {**row, "lr": lr, "steps_per_s": rate, "samples_per_s": rate * stage.batch_size})
        if tc.val_every and run.step % tc.val_every == 0 and run.step < stage.max_steps:
            if run.rank == 0:
                _log(run, stage.validate(run))
            _save(run, stage.folder)
        if stage.ckpt_every and run.step % stage.ckpt_every == 0:
            _save(run, f"step_{run.step:07d}")
        if save_every_s > 0 and time.monotonic() - saved_at >= save_every_s and run.step < stage.max_steps:
            _save(run, stage.folder)  # wall-clock insurance; DDP ranks may disagree on time, but only rank 0 writes
            saved_at = time.monotonic()


def main(argv: list[str] | None = None) -> int:
    # OpenMP threads that spin while waiting collapse throughput when the cores are shared (data
    # workers, other jobs): measured 10x slower steps on a loaded 2-core machine. Only effective
    # when torch is not imported yet (the console script, torchrun -m).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.print_config and (args.data is None or args.out is None):
        parser.error("the following arguments are required: --data, --out")

    def body() -> int:
        cfg = config_from_args(args)
        if args.print_config:
            from irdp_data.config import config_yaml

            print(config_yaml(cfg), end="")
            return 0
        out = run(TrainJob.from_args(args), cfg)
        if int(os.environ.get("RANK", "0")) == 0:
            print(f"checkpoint: {out}")
        return 0

    try:
        return guarded(body)
    finally:
        _shutdown_distributed()


def _shutdown_distributed() -> None:
    if "torch.distributed" in sys.modules:
        import torch.distributed as dist

        if dist.is_initialized():
            dist.destroy_process_group()


if __name__ == "__main__":
    sys.exit(main())
