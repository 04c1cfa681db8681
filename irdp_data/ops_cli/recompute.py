"""Recompute adaptive stiffness and virtual targets of a dataset in place with new ACP parameters.

  irdp-data recompute lab.zarr --f-min 1.0 --k-min 100
  irdp-data recompute lab.zarr --ft-calibration ft.yaml

`stiffness` and `virtual_target` are pure functions of the stored `wrench_world` and `tcp_pos`
(paper Sec. III-C): k = k_max below f_min, k_min above f_max, linear between, on |f| of the world
force; x_vt = x_tcp - f / k. Parameters not given keep the dataset's. The dataset's
`stiffness_params`, its ingest configuration and each episode's provenance are updated and a
`history` entry records before and after. Rebuilt beside the dataset and swapped in atomically.
With --ft-calibration the wrench itself is corrected first (docs/sensor.md): the reading behind
the stored `wrench_tcp` (the episode's own correction undone) gets the new bias and tool weight,
then `wrench_world`, stiffness and virtual target follow.
"""

from __future__ import annotations

import argparse

from irdp_data.errors import ConfigError
from irdp_data.ops_cli._common import say

HELP = "recompute stiffness and virtual targets in place with new --f-min/--f-max/--k-min/--k-max or --ft-calibration"

_FLAGS = {
    "f_min": "f_min_n",
    "f_max": "f_max_n",
    "k_min": "k_min_n_per_m",
    "k_max": "k_max_n_per_m",
    "k_high": "k_high_n_per_m",
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DATASET", help="dataset to edit")
    p.add_argument(
        "--f-min", type=float, help="force [N] below which k = k_max (default: the dataset's; the paper's 0.5)"
    )
    p.add_argument(
        "--f-max", type=float, help="force [N] above which k = k_min (default: the dataset's; the paper's 5)"
    )
    p.add_argument("--k-min", type=float, help="lowest stiffness [N/m] (default: the dataset's; the paper's 200)")
    p.add_argument("--k-max", type=float, help="highest stiffness [N/m] (default: the dataset's; the paper's 10000)")
    p.add_argument(
        "--k-high", type=float, help="stiffness across the force [N/m] (default: the dataset's; the paper's 10000)"
    )
    p.add_argument("--ft-calibration", metavar="FT.yaml", help="correct the wrench with this sensor calibration first")


def run(args: argparse.Namespace) -> int:
    from irdp_data.dataset_ops import recompute_stiffness, recompute_wrench

    changes = {field: getattr(args, flag) for flag, field in _FLAGS.items() if getattr(args, flag) is not None}
    if not changes and not args.ft_calibration:
        raise ConfigError(
            "recompute: expected at least one of --f-min, --f-max, --k-min, --k-max, --k-high, --ft-calibration"
        )
    lines = []
    if args.ft_calibration:
        from irdp_data.ft_calibration import FtCalibration
        from irdp_data.ft_file import read_ft_file

        lines += recompute_wrench(
            args.dataset, FtCalibration(**read_ft_file(args.ft_calibration)["ft_calibration"])
        ).lines
    if changes:
        lines += recompute_stiffness(args.dataset, changes).lines
    return say(lines)
