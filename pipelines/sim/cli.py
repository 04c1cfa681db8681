"""`irdp-sim`: MuJoCo contact-rich tasks that record kinesthetic-teaching demonstrations."""

from __future__ import annotations

import sys

from irdp_data.cli_runner import run_cli

__all__ = ["main"]

SUBCOMMANDS = {
    "record": "pipelines.sim.record_cli",
    "tasks": "pipelines.sim.tasks_cli",
    "check-variant": "pipelines.sim.check_cli",
}


def main(argv: list[str] | None = None) -> int:
    return run_cli(
        "irdp-sim",
        "Simulated visual-force demonstrations (box_flip, switch_toggle, hole_insert) as MCAP / ROS bags.",
        SUBCOMMANDS,
        argv,
    )


if __name__ == "__main__":
    sys.exit(main())
