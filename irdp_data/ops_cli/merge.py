"""Merge datasets into a new one, episodes in the order given; the inputs are not changed.

  irdp-data merge week1.zarr week2.zarr --out lab.zarr

The inputs must share the grid rate, the stiffness parameters (`irdp-data recompute` one of them
first) and the arrays; camera frames of another size are resized to the first input's. An
episode whose source (sha256 and segment) is already taken from an earlier input is skipped.
"""

from __future__ import annotations

import argparse

from irdp_data.ops_cli._common import say

HELP = "merge datasets A B ... into a new dataset (frames resized to A's, duplicates skipped)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", metavar="DATASET", help="two or more datasets, in order")
    p.add_argument("--out", "-o", required=True, metavar="DST", help="new dataset (must not exist)")


def run(args: argparse.Namespace) -> int:
    from irdp_data.dataset_ops import merge_datasets

    return say(merge_datasets(args.inputs, args.out).lines)
