"""Copy a subset of a dataset's episodes into a new dataset; the source is not changed.

  irdp-data filter lab.zarr --out flip_ok.zarr --task box_flip --success-only
  irdp-data filter lab.zarr --out first10.zarr --episodes 0-9

The new dataset keeps the source's configuration and each episode's provenance and labels, and
its `history` says where it came from. It is written beside --out and renamed into place when
complete, so a crash leaves no partial dataset.
"""

from __future__ import annotations

import argparse

from irdp_data.ops_cli._common import add_selection, say, selection_of

HELP = "copy selected episodes (--episodes, --task, --success-only) into a new dataset"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", metavar="SRC", help="dataset to read")
    p.add_argument("--out", "-o", required=True, metavar="DST", help="new dataset (must not exist)")
    add_selection(p)


def run(args: argparse.Namespace) -> int:
    from irdp_data.dataset_ops import filter_dataset

    return say(filter_dataset(args.source, args.out, selection_of(args)).lines)
