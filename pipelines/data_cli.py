"""`irdp-data`: the data floor's commands (`irdp_data.cli`) and the two that reach an upper floor,
dispatched from here so the ground floor never loads them: `viz` (the Rerun viewer) and `replay`
with `--actions-out` (a checkpoint's runner)."""

from __future__ import annotations

import sys

from irdp_data import cli as data_cli

__all__ = ["main", "SUBCOMMANDS"]

SUBCOMMANDS = {**data_cli.SUBCOMMANDS, "replay": "pipelines.replay_cli", "viz": "viewer.cli"}


def main(argv: list[str] | None = None) -> int:
    return data_cli.main(argv, SUBCOMMANDS)


if __name__ == "__main__":
    sys.exit(main())
