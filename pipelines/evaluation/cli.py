"""irdp-eval's command line: flags from EvalConfig and InferenceConfig, then `evaluate`."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from irdp_data.cli_runner import configure_logging, guarded
from irdp_data.errors import ConfigError
from irdp_model.inference_config import InferenceConfig
from pipelines.evaluation.config import EvalConfig

__all__ = ["build_parser", "main", "EVAL_FLAGS", "INFERENCE_FLAGS"]

EVAL_FLAGS = (
    "task",
    "trials",
    "seed_base",
    "method",
    "variant",
    "disturb",
    "latency_ms",
    "camera_size",
    "image_size",
    "wrench_mean_s",
    "max_seconds",
    "plots",
    "rerun",
    "server_timeout_s",
    "sensor_bias",
    "tool_mass",
    "sensor_com",
    "sensor_offset",
    "ft_calibration",
    "tcp_frame",
)
INFERENCE_FLAGS = ("mode", "exec_horizon", "latency_steps", "fast_path")  # the InferenceConfig fields given as flags


def build_parser(description: str = "") -> argparse.ArgumentParser:
    from irdp_data.config import add_config_flags, add_config_options

    p = argparse.ArgumentParser(
        prog="irdp-eval", description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (e.g. runs/flip/last); not with --server")
    p.add_argument(
        "--server",
        default=None,
        metavar="ENDPOINT",
        help="run the policy of a running irdp-serve instead, e.g. tcp://127.0.0.1:5555",
    )
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument(
        "--data", type=Path, default=None, help="the training dataset: camera/image size, wrench window, recorded seeds"
    )
    add_config_options(p, "EvalConfig's fields, the inference ones in a section `inference:`")
    add_config_flags(p, EvalConfig, EVAL_FLAGS)
    add_config_flags(p, InferenceConfig, INFERENCE_FLAGS, section="inference")
    p.add_argument("--threads", type=int, default=0, help="torch threads (default 0: torch's default)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None, description: str = "") -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads: no spinning threads on a shared CPU
    os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco loads (the task registry imports it)
    args = build_parser(description).parse_args(argv)

    def body() -> int:
        from irdp_data.config import config_from_args
        from pipelines.evaluation.run import evaluate
        from pipelines.sim.tasks import get_task

        cfg = config_from_args(EvalConfig, args)
        get_task(cfg.task)
        if (args.checkpoint is None) == (args.server is None):
            raise ConfigError("irdp-eval: expected exactly one of --checkpoint and --server")
        if args.threads > 0:
            import torch

            torch.set_num_threads(args.threads)
        configure_logging(prefix="irdp-eval: ", packages=["pipelines", "irdp_model"])
        s = evaluate(args.checkpoint, cfg, args.out, data=args.data, progress=not args.no_progress, server=args.server)
        print(
            f"{s['method']} on {s['task']}: {s['n_success']}/{s['n_trials']} successes "
            f"({s['n_failure_force']} force-limit failures, {s['n_timeout']} time-outs); {args.out / 'results.md'}"
        )
        return 0

    return guarded(body)
