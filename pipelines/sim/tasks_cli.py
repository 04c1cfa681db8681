"""List the simulated tasks with their success and failure rules and their hard variants.

irdp-sim tasks
"""

from __future__ import annotations

import argparse

__all__ = ["HELP", "add_arguments", "run"]

HELP = "list tasks, their success and failure rules, and their hard variants"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    del parser  # no options


def run(args: argparse.Namespace) -> int:
    from pipelines.sim.tasks import TASK_NAMES, get_task

    for name in TASK_NAMES:
        task = get_task(name)
        print(f"{name}: {task.summary}")
        print(f"  success: {task.success_rule}")
        print(f"  failure: {task.failure_rule}")
        print(f"  episode: up to {task.max_duration_s:g} s of sim time, 10 Hz control, 500 Hz physics")
        print(f"  --variant hard: {task.hard_summary}")
        ranges = ", ".join(f"{k} {lo:g}-{hi:g}" for k, (lo, hi) in task.hard_ranges.items())
        print(f"    hidden, per seed: {ranges}")
    return 0
