"""`irdp-data replay` with a policy: the data floor's replay (`irdp_data.replay`: a recording through
the live observation path, its rows written), plus --actions-out, which feeds those rows one per
control step to a checkpoint's runner (consistent inference) and writes its targets.

The policy part needs the torch stack (`pip install 'irdp[train]'`) and loads only when asked for.
"""

from __future__ import annotations

import argparse

import numpy as np

from irdp_data import replay
from irdp_data.errors import ConfigError

__all__ = ["HELP", "add_arguments", "run"]

HELP = replay.HELP


def add_arguments(p: argparse.ArgumentParser) -> None:
    replay.add_arguments(p)
    p.add_argument("--actions-out", metavar="A.npz", help="with --checkpoint: write the runner's targets, one per row")
    p.add_argument("--seed", type=int, default=0, help="runner noise seed for --actions-out (default 0)")
    p.add_argument("--exec-horizon", type=int, default=6, help="h_e: steps per chunk for --actions-out (default 6)")
    p.add_argument("--latency", type=int, default=1, help="latency steps l for --actions-out (default 1)")


def run(args: argparse.Namespace) -> int:
    if args.actions_out and not args.checkpoint:
        raise ConfigError("--actions-out: expected --checkpoint CK as well")
    rows = replay.write_rows(args)
    if args.actions_out:
        from irdp_model.deploy_rows import run_rows  # the torch side, only here

        targets = run_rows(
            args.checkpoint, rows, seed=args.seed, exec_horizon=args.exec_horizon, latency_steps=args.latency
        )
        np.savez(args.actions_out, **targets)
        print(f"{args.actions_out}: {len(targets['pos_m'])} targets from {args.checkpoint}")
    return 0
