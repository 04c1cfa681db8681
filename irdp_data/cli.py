"""The data floor's commands of `irdp-data`: inspect, ingest, info, replay, export, import-lerobot, and the
dataset operations (filter, merge, remove, recompute).

The `irdp-data` program itself is `pipelines.data_cli`, which adds the commands that need an upper
floor (`viz`, `replay --actions-out`); this module's `main` runs the data commands alone.
"""

from __future__ import annotations

import os
import sys

from irdp_data.cli_runner import run_cli

# Set before numpy and OpenCV load their OpenBLAS: the data commands multiply 3x3 to 6x6
# matrices at most, and each library's worker thread only spins (~0.1 CPU s a run, measured on
# a one-minute ingest), taking that from the decoding threads on a small machine.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = ["main", "SUBCOMMANDS"]

SUBCOMMANDS = {
    "inspect": "irdp_data.inspect",
    "ingest": "irdp_data.ingest.cli",
    "info": "irdp_data.info",
    "check": "irdp_data.check",
    "replay": "irdp_data.replay",
    "export": "irdp_data.export.cli",
    "import-lerobot": "irdp_data.export.lerobot_import",
    "filter": "irdp_data.ops_cli.filter",
    "merge": "irdp_data.ops_cli.merge",
    "remove": "irdp_data.ops_cli.remove",
    "recompute": "irdp_data.ops_cli.recompute",
    "calibrate-ft": "irdp_data.calibrate_cli",
}


def main(argv: list[str] | None = None, subcommands: dict[str, str] = SUBCOMMANDS) -> int:
    return run_cli(
        "irdp-data",
        "Kinesthetic-teaching recordings (MCAP, ROS 2 bags, ROS 1 bags) to synchronized Zarr datasets.",
        subcommands,
        argv,
    )


if __name__ == "__main__":
    sys.exit(main())
