"""Training throughput on this machine: steps/s and samples/s of a full optimiser step for the
`default` and `paper` presets, and the data loader's samples/s alone (same run, same dataset).

Target: the loader delivers at least 2x the samples/s that a training step consumes (ratio column).

    python benchmarks/train.py                       # synthetic 96x96 dataset, both presets
    python benchmarks/train.py --data flip.zarr      # a real (sim) dataset
    python benchmarks/train.py --presets default --steps 5
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as irdp-train does (see docs/training.md)
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "model"))

from _results import markdown_table, write_section  # noqa: E402


def _dataset(path: str | None, tmp: Path) -> Path:
    if path:
        return Path(path)
    from synthetic import write_synthetic_dataset

    return write_synthetic_dataset(tmp / "bench.zarr", n_episodes=6, n_steps=120, image_hw=(96, 96))


def _train_rate(cfg, batch: dict, steps: int) -> tuple[float, float]:
    """(wall, process CPU) seconds per optimiser step, medians of `steps` after one warm-up.

    CPU seconds are the robust number on a shared machine: other processes stretch the wall
    time but not the work done (with 1 thread there is no OpenMP spinning in it either)."""
    from irdp_model.diffusion import NoiseSchedule
    from irdp_model.normalizer import Normalizer
    from irdp_model.policy import build_model
    from irdp_model.policy_train import diffusion_loss

    torch.manual_seed(0)
    model = build_model(cfg).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    stats = {
        k: (v.reshape(-1, v.shape[-1]).min(0).values.numpy(), v.reshape(-1, v.shape[-1]).max(0).values.numpy())
        for k, v in batch.items()
        if k in ("proprio", "wrench", "action")
    }
    norm, sched = Normalizer(stats), NoiseSchedule(cfg.diffusion)
    times, cpu = [], []
    for _ in range(steps + 1):
        t0, c0 = time.perf_counter(), time.process_time()
        eps = torch.randn(batch["action"].shape)
        k = torch.randint(0, cfg.diffusion.train_steps, (eps.shape[0],))
        loss = diffusion_loss(model, norm, sched, batch, eps, k)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    times, cpu = sorted(times[1:]), sorted(cpu[1:])
    return times[len(times) // 2], cpu[len(cpu) // 2]


def _loader_rate(cfg, data: Path, workers: int, n_batches: int) -> float:
    from irdp_model.windows import WindowBatchSampler, WindowDataset, collate

    ds = WindowDataset(data, cfg.window)
    loader = torch.utils.data.DataLoader(
        ds,
        batch_sampler=WindowBatchSampler(len(ds), cfg.train.batch_size, 0),
        num_workers=workers,
        collate_fn=collate,
        prefetch_factor=4 if workers else None,
    )
    it = iter(loader)
    next(it)  # worker start-up is not throughput
    t0 = time.perf_counter()
    for _ in range(n_batches):
        next(it)
    rate = n_batches * cfg.train.batch_size / (time.perf_counter() - t0)
    del it
    return rate


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=None, help="dataset to read (default: a synthetic 96x96 one)")
    p.add_argument("--presets", default="default,paper")
    p.add_argument("--steps", type=int, default=4, help="timed optimiser steps per preset")
    p.add_argument("--loader-batches", type=int, default=10)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--threads", type=int, default=0, help="torch threads for the training step (0: torch's default)")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    from irdp_model.config import resolve_config
    from irdp_model.windows import WindowBatchSampler, WindowDataset, collate

    load_before = os.getloadavg()[0]
    print(f"torch {torch.__version__}, OMP_WAIT_POLICY={os.environ['OMP_WAIT_POLICY']}, load average {load_before:.2f}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        data = _dataset(args.data, Path(tmp))
        for preset in args.presets.split(","):
            cfg = resolve_config(preset)
            ds = WindowDataset(data, cfg.window)
            batch = collate([ds[i] for i in next(iter(WindowBatchSampler(len(ds), cfg.train.batch_size, 0)))])
            step_s, cpu_s = _train_rate(cfg, batch, args.steps)
            consumed = cfg.train.batch_size / step_s
            loader = _loader_rate(cfg, data, args.workers, args.loader_batches)
            loader0 = _loader_rate(cfg, data, 0, max(2, args.loader_batches // 3))
            rows.append((preset, cfg.train.batch_size, 1 / step_s, cpu_s, consumed, loader0, loader, loader / consumed))
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    head = (
        "preset",
        "batch",
        "steps/s",
        "CPU s/step",
        "train samples/s",
        "loader samples/s (0 workers)",
        f"loader samples/s ({args.workers} workers)",
        "loader / train",
    )
    cells = [
        (
            r[0],
            r[1],
            f"{r[2]:.3f}",
            f"{r[3]:.2f}",
            f"{r[4]:.1f}",
            f"{r[5]:.0f}",
            f"{r[6]:.0f}",
            f"{r[7]:.1f}x {'ok' if r[7] >= 2 else 'BELOW 2x'}",
        )
        for r in rows
    ]
    body = f"Training step with {torch.get_num_threads()} threads, torch {torch.__version__}.\n\n" + markdown_table(
        head, cells
    )
    print(body)
    write_section("train", body, load_before=load_before)
    return 0 if all(r[7] >= 2 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
