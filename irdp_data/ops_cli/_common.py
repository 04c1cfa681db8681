"""What the dataset-operation subcommands share: the selection flags and printing a result."""

from __future__ import annotations

import argparse

from irdp_data.selection import Selection

EPISODES_HELP = "episode indices and inclusive ranges, e.g. 0-9,12 (negative counts from the end)"


def add_selection(p: argparse.ArgumentParser) -> None:
    p.add_argument("--episodes", metavar="LIST", help=EPISODES_HELP + " (default: all)")
    p.add_argument("--task", help="only episodes with this task label (several: comma-separated)")
    p.add_argument("--success-only", action="store_true", help="only episodes labelled success=true")


def selection_of(args: argparse.Namespace) -> Selection:
    return Selection(args.episodes, args.task, args.success_only)


def say(lines: list[str]) -> int:
    print("\n".join(lines))
    return 0
