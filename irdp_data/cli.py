"""`irdp-data`: inspect, ingest, info, replay, viz, export, and the dataset operations (filter, merge, remove, recompute).

Each subcommand lives in its own module exposing HELP, add_arguments(parser) and run(args) -> int.
Errors a user can hit (IrdpError) print as one line without a traceback and exit 2.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import os
import sys
from collections.abc import Callable

from irdp_data.errors import IrdpError

# Set before numpy and OpenCV load their OpenBLAS: the data commands multiply 3x3 to 6x6
# matrices at most, and each library's worker thread only spins (~0.1 CPU s a run, measured on
# a one-minute ingest), taking that from the decoding threads on a small machine.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__ = ["main", "run_cli", "guarded"]

SUBCOMMANDS = {
    "inspect": "irdp_data.inspect",
    "ingest": "irdp_data.ingest.cli",
    "info": "irdp_data.info",
    "replay": "irdp_data.replay",
    "viz": "viewer.cli",
    "export": "irdp_data.export.cli",
    "import-lerobot": "irdp_data.export.lerobot_import",
    "filter": "irdp_data.ops_cli.filter",
    "merge": "irdp_data.ops_cli.merge",
    "remove": "irdp_data.ops_cli.remove",
    "recompute": "irdp_data.ops_cli.recompute",
    "calibrate-ft": "irdp_data.calibrate_cli",
}


def run_cli(prog: str, description: str, subcommands: dict[str, str], argv: list[str] | None) -> int:
    """Shared entry point of the toolkit's multi-command CLIs (irdp-data, irdp-sim)."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules = {}
    args_in = sys.argv[1:] if argv is None else argv
    # A command named first needs only its own module: the others' imports (~30 ms) are not
    # paid for a one-minute ingest. `--help`, a typo or no command list them all.
    if args_in and args_in[0] in subcommands:
        subcommands = {args_in[0]: subcommands[args_in[0]]}
    for name, module_name in subcommands.items():
        module = importlib.import_module(module_name)
        modules[name] = module
        p = sub.add_parser(
            name, help=module.HELP, description=module.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
        )
        module.add_arguments(p)
    args = parser.parse_args(argv)
    return guarded(lambda: modules[args.command].run(args))


def guarded(body: Callable[[], int | None]) -> int:
    """Run a command's body the way every toolkit CLI does: an IrdpError is one line on stderr and
    exit 2 (no traceback), Ctrl-C exits 130; otherwise the body's exit code (None = 0)."""
    try:
        return int(body() or 0)
    except IrdpError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `irdp-data inspect ... | head`: the reader left, nothing to say
        _silence_stdout()
        return 141
    except OSError as err:  # the file system refused (disk full, permissions): the OS's one line
        where = f"{err.filename}: " if err.filename else ""
        print(f"error: {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def _silence_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush does not raise again."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def main(argv: list[str] | None = None) -> int:
    code = run_cli(
        "irdp-data",
        "Kinesthetic-teaching recordings (MCAP, ROS 2 bags, ROS 1 bags) to synchronized Zarr datasets.",
        SUBCOMMANDS,
        argv,
    )
    if argv is None:  # the command line's call: the interpreter exits next
        # Its final collections then skip every object alive: ~45 ms less at exit once zarr is
        # loaded; objects are freed as always.
        gc.freeze()
    return code


if __name__ == "__main__":
    sys.exit(main())
