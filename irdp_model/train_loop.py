"""The training loop every method shares, and the pieces of a training step.

A method's trainer (irdp_model/policy_train.py, irdp_model/rdp_train.py) builds one `TrainRun` per
stage, each carrying a `Stage` (what differs: batches, loss, validation, checkpoint files);
`run_stages` trains them in turn with logs, validation, checkpoints, --resume and Ctrl-C.

Resume is exact: a checkpoint holds the weights, EMA, optimiser, the global and the noise RNG
states and the step, and the batches of step s are a function of (seed, s) (`WindowBatchSampler`).
Ctrl-C is held until the step in progress is done (`_HeldInterrupt`), so the checkpoint it writes
is a step boundary; a second Ctrl-C stops at once without saving.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from irdp_data.errors import ConfigError

__all__ = [
    "Stage",
    "TrainRun",
    "lr_factor",
    "ema_update",
    "model_inputs",
    "to_device",
    "setup_distributed",
    "training_data",
    "adamw",
    "ignore_sigint",
    "run_stages",
]

log = logging.getLogger(__name__)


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


def to_device(batch: dict[str, Any], device: Any) -> dict[str, Any]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def setup_distributed(device_name: str) -> tuple[int, int, Any]:
    """(rank, world size, device); initialises torch.distributed when started by torchrun."""
    import torch

    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if device_name == "auto":
        device_name = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(device_name)  # a name TrainConfig accepted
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


def training_data(data: str | Path, cfg: Any, rank: int = 0) -> tuple[Any, Any, Any, dict[str, Any] | None]:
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
        log.info("%s: training on %d of %d episodes", data, len(chosen), n_total)
    train_set = WindowDataset(data, cfg.window, train_eps, augment=True)
    val_set = WindowDataset(data, cfg.window, val_eps, augment=False) if val_eps else None
    return train_set, val_set, Normalizer(train_set.lowdim_stats()), ds.attrs.get("ingest_config")


def adamw(tc: Any, module: Any) -> Any:
    """AdamW over `module.param_groups()` (vision, rest): the vision encoder at vision_lr_scale x LR.
    Each group keeps its `base_lr` (what the schedule scales)."""
    import torch

    vision, rest = module.param_groups()
    groups = [{"params": rest, "lr": tc.lr, "base_lr": tc.lr}]
    if vision:
        groups.append({"params": vision, "lr": tc.lr * tc.vision_lr_scale, "base_lr": tc.lr * tc.vision_lr_scale})
    return torch.optim.AdamW(groups, lr=tc.lr, weight_decay=tc.weight_decay, betas=(0.95, 0.999))


def ignore_sigint(_worker_id: int = 0) -> None:
    """A data-loader worker's init: Ctrl-C at a terminal reaches the whole process group, and the
    main process, not the workers, decides when to stop (at a step boundary)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# --------------------------------------------------------------------------------------------
# A stage and its run


@dataclass
class Stage:
    """What one training stage brings to the loop (`_train_stage`, written once for every method)."""

    max_steps: int
    warmup_steps: int  # of the linear warm-up before the cosine decay (`lr_factor`)
    batch_size: int  # samples per step (for samples_per_s)
    batches: Callable[[TrainRun], Iterator[Any]]  # the training batches from run.step on (made after a resume)
    loss: Callable[[TrainRun, Any], tuple[Any, dict[str, float]]]  # a batch -> (loss tensor, extra scalars to log)
    validate: Callable[[TrainRun], dict[str, float]]  # held-out metrics of the EMA weights (rank 0)
    write_policy: Callable[[TrainRun, Path], None]  # a checkpoint's inference files into a folder
    trained: Callable[[TrainRun], tuple[Any, Any]]  # the (module, its EMA copy) a step clips, steps and averages
    folder: str = "last"  # its resumable checkpoint, under OUT
    ckpt_every: int = 0  # also OUT/step_XXXXXXX/ every that many steps (0: never)
    name: str | None = None  # a multi-stage run's rows carry {"stage": name}
    desc: str | None = None  # the progress bar's label
    log_offset: int = 0  # TensorBoard / wandb step = log_offset + step (one increasing axis over the stages)


@dataclass
class TrainRun:
    """Everything one stage trains with; its trainer builds it."""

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
    stage: Stage | None = None  # set by the trainer
    step: int = 0
    logger: Any = None  # irdp_model.metrics_log.MetricsLogger, set by run_stages()
    ingest_config: dict[str, Any] | None = None  # the dataset's, stored in each checkpoint's config.json


def _rng_state(run: TrainRun) -> dict[str, Any]:
    import torch

    state = {"torch": torch.get_rng_state()}
    if run.noise_gen is not None:
        state["noise"] = run.noise_gen.get_state()
    return state


def _save(run: TrainRun, name: str) -> None:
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


def _resume(run: TrainRun) -> None:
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


def _train_step(run: TrainRun, batch: Any) -> dict[str, float]:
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


def _log(run: TrainRun, row: dict[str, Any]) -> None:
    # rank 0 only: the logger is disabled elsewhere
    run.logger.log(run.step, row, stage=run.stage.name, step_offset=run.stage.log_offset)


# --------------------------------------------------------------------------------------------
# The loop


def run_stages(job: Any, cfg: Any, stages: Iterator[TrainRun], folders: tuple[str, ...]) -> Path:
    """The loop of every method: each stage in turn (`stages` builds the next one when asked: a
    stage may need the trained one before it) is resumed if --resume finds its checkpoint,
    skipped if that was finished, else trained with periodic logs / validation / checkpoints and
    saved. `job`: a train.TrainJob; `folders`: the stages' checkpoints under OUT (a fresh run
    refuses a folder holding one). --resume on a finished run writes nothing."""
    from irdp_model.checkpoint import find_checkpoint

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
                logger = _open_logs(job, cfg, run)
            run.logger = logger
            _train_stage(run, job)
    finally:
        if logger is not None:
            logger.close()
    if logger is None and run is not None:
        print(f"{out}: the run is finished (step {run.step} of max_steps {run.stage.max_steps}); nothing to do")
    return out / folders[-1]


def _open_logs(job: Any, cfg: Any, run: TrainRun) -> Any:
    """The run folder's config.yaml and the metrics logger (rank 0 writes)."""
    from irdp_data.config import save_config
    from irdp_model.metrics_log import MetricsLogger

    if run.rank == 0:
        job.out.mkdir(parents=True, exist_ok=True)
        save_config(cfg, job.out / "config.yaml")
    logger = MetricsLogger(
        job.out,
        enabled=run.rank == 0,
        wandb_project=job.wandb,
        config=asdict(cfg),
        resume_step=run.stage.log_offset + run.step if job.resume else None,
    )
    if run.rank == 0:
        print(logger.where(), flush=True)
    return logger


class _HeldInterrupt:
    """Holds the first Ctrl-C (SIGINT) until `check()`, called between steps; a second one raises at
    once (`forced`). Only the main thread can install a signal handler; elsewhere it is a no-op."""

    def __enter__(self) -> _HeldInterrupt:
        self.pending, self.forced = False, False
        self._installed = threading.current_thread() is threading.main_thread()
        if self._installed:
            self._previous = signal.signal(signal.SIGINT, self._hold)
        return self

    def _hold(self, _signum: int, _frame: Any) -> None:
        if self.pending:
            self.forced = True
            raise KeyboardInterrupt
        self.pending = True

    def check(self) -> None:
        if self.pending:
            raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        if self._installed:  # a handler set outside Python reads as None: give back Python's default
            signal.signal(signal.SIGINT, self._previous if self._previous is not None else signal.default_int_handler)


def _train_stage(run: TrainRun, job: Any) -> None:
    """Train one stage to its max_steps, then validate and save; Ctrl-C saves the last whole step and stops."""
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
    held = _HeldInterrupt()
    try:
        with held:
            _loop(run, batches, bar, job.save_every_min * 60.0, held)
    except KeyboardInterrupt:  # Ctrl-C: keep what was trained, for --resume
        bar.close()
        if run.step > steps0 and not held.forced:
            _save(run, stage.folder)
            if run.rank == 0:
                log.warning(
                    "interrupted at step %d: saved %s; --resume continues from it", run.step, run.out / stage.folder
                )
        elif run.rank == 0:
            log.warning("interrupted in step %d: not saved; --resume continues from the last save", run.step + 1)
        raise
    bar.close()
    if run.rank == 0:
        _log(run, stage.validate(run))
    _save(run, stage.folder)


def _loop(run: TrainRun, batches: Iterator[Any], bar: Any, save_every_s: float, held: _HeldInterrupt) -> None:
    tc, stage = run.cfg.train, run.stage
    t0, steps0, saved_at = time.perf_counter(), run.step, time.monotonic()
    while run.step < stage.max_steps:
        held.check()  # a step boundary: what a Ctrl-C saves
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
