"""irdp-train: train ImplicitRDP (or a variant / the DP baseline) on an irdp Zarr dataset.

  irdp-train --data flip.zarr --out runs/flip                    # CPU-sized default preset
  irdp-train --preset paper --data flip.zarr --out runs/paper    # the paper's model size
  irdp-train --preset paper --print-config > paper.yaml        # the whole resolved configuration
  irdp-train --config paper.yaml --data flip.zarr --out runs/paper   # the same run, from the file
  irdp-train --data flip.zarr --out runs/flip --resume           # continues exactly where it stopped
  irdp-train --data flip.zarr --out runs/smoke --max-steps 20    # a quick smoke run
  irdp-train --variant dp --data flip.zarr --out runs/flip_dp    # the vision-only DP baseline
  torchrun --nproc-per-node 4 -m irdp_model.train --data ...     # DDP (gloo on CPU, NCCL on GPU)

The run folder gets config.yaml (resolved), metrics.jsonl (one JSON row per log step and per
validation), the same scalars as TensorBoard event files when `tensorboard` is installed
(`pip install 'irdp[tensorboard]'`; a wandb run too with --wandb), last/ (updated at every
validation and at the end) and step_XXXXXXX/ every train.ckpt_every steps. Checkpoints load
with `Policy.load(folder)`.
Configuration: preset -> --variant -> --config FILE -> --set -> the flags below. The method
(`architecture`) picks its trainer (irdp_model/methods.py); the loop is irdp_model/train_loop.py.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from irdp_data.cli_runner import configure_logging, guarded

__all__ = ["main", "run", "TrainJob", "build_parser", "config_from_args"]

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
    from irdp_model.variants import VARIANTS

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
        choices=list(VARIANTS),
        help="ablation / baseline (irdp_model/config.py VARIANTS; docs/training.md): dp is the CNN U-Net baseline, "
        "rdp RDP (tokenizer then latent diffusion, in one run)",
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


def run(job: TrainJob, cfg: Any) -> Path:
    """Build the method's stages (irdp_model/methods.py) and train them (`run_stages`); returns the final checkpoint folder."""
    from irdp_model.methods import method
    from irdp_model.metrics_log import require_wandb
    from irdp_model.train_loop import run_stages

    require_wandb(job.wandb)  # before the dataset and model are built
    trainer = method(cfg.architecture)
    return run_stages(job, cfg, trainer.stages(job.data, job.out, cfg), trainer.folders)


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
        configure_logging(packages=["irdp_model"])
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
