"""Remove episodes from a dataset in place: a bad take, a failed demo.

  irdp-data remove lab.zarr --episodes 3,7-9 --yes

The dataset is rebuilt without them beside itself and swapped in atomically: a crash leaves the
old dataset or the new one, never a mix, and the next operation finishes or cleans up. Later
episodes are renumbered (printed). Removing every episode is refused. Without a terminal the
command needs --yes.
"""

from __future__ import annotations

import argparse
import sys

from irdp_data.errors import ConfigError
from irdp_data.ops_cli._common import EPISODES_HELP, say

HELP = "remove episodes from a dataset in place (atomic; asks first, --yes without a terminal)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DATASET", help="dataset to edit")
    p.add_argument("--episodes", required=True, metavar="LIST", help=EPISODES_HELP)
    p.add_argument("--yes", "-y", action="store_true", help="do not ask for confirmation")


def run(args: argparse.Namespace) -> int:
    from irdp_data.dataset_ops import remove_episodes
    from irdp_data.selection import parse_episode_spec
    from irdp_data.store import open_dataset

    if not args.yes:
        ds = open_dataset(args.dataset)
        gone = parse_episode_spec(args.episodes, ds.n_episodes)
        if not sys.stdin.isatty():
            raise ConfigError(
                f"remove: would remove episodes {gone} of {args.dataset}; pass --yes to confirm (no terminal to ask)"
            )
        answer = input(f"remove {len(gone)} of {ds.n_episodes} episodes ({args.episodes}) from {args.dataset}? [y/N] ")
        if answer.strip().lower() not in ("y", "yes"):
            print("nothing removed")
            return 1
    return say(remove_episodes(args.dataset, args.episodes).lines)
