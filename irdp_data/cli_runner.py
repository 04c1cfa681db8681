"""The command-line plumbing every floor's tools share: one parser per multi-command CLI, and one
way to turn what a command raises into a line and an exit code.

A subcommand is a module exposing HELP, add_arguments(parser) and run(args) -> int. Errors a
user can hit (IrdpError) print as one line without a traceback and exit 2. A command whose
optional dependencies are not installed says which extra to install.

Output convention: results (tables, JSON, the paths written) go to stdout; warnings and progress
notes go through module loggers (`logging.getLogger(__name__)`), which `configure_logging` sends
to stderr as plain lines. The error line of a failing command is printed here, by `guarded`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Callable, Iterable
from types import ModuleType

from irdp_data.errors import ConfigError, IrdpError

__all__ = ["run_cli", "guarded", "missing_extra", "configure_logging", "EXTRA_OF"]

# The third-party packages behind each install extra (pyproject.toml's optional-dependencies):
# a missing one is named with the extra that brings it.
EXTRA_OF = {
    "torch": "train",
    "safetensors": "train",
    "mujoco": "sim",
    "rerun": "viz",
    "matplotlib": "viz",
    "zmq": "serve",
    "msgpack": "serve",
    "ray": "cluster",
}


class _StderrLines(logging.Handler):
    """Each record as one line on the stderr of the moment (a redirect, pytest's capture), written
    above tqdm's progress bars when tqdm is loaded."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = self.format(record)
            tqdm = sys.modules.get("tqdm")
            if tqdm is not None:
                tqdm.tqdm.write(text, file=sys.stderr)
            else:
                print(text, file=sys.stderr, flush=True)
        except Exception:
            self.handleError(record)


def configure_logging(verbosity: int = 0, prefix: str = "", packages: Iterable[str] = ()) -> None:
    """Send the log records of this package and of `packages` (the caller's) to stderr as plain
    lines (`prefix` + message): notes and warnings by default, warnings only at verbosity -1
    (--quiet), debug lines too at 1 (-v); other libraries' warnings as Python shows them anyway.
    Called once per command; calling it again replaces the settings."""
    root = logging.getLogger()
    handler = next((h for h in root.handlers if isinstance(h, _StderrLines)), None)
    if handler is None:
        handler = _StderrLines()
        root.addHandler(handler)
    handler.setFormatter(logging.Formatter(f"{prefix}%(message)s"))
    level = logging.WARNING if verbosity < 0 else logging.DEBUG if verbosity > 0 else logging.INFO
    for name in {__name__.split(".")[0], *packages}:
        logging.getLogger(name).setLevel(level)


def run_cli(prog: str, description: str, subcommands: dict[str, str], argv: list[str] | None) -> int:
    """Shared entry point of the toolkit's multi-command CLIs (irdp-data, irdp-sim)."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    common = argparse.ArgumentParser(add_help=False)
    loud = common.add_mutually_exclusive_group()
    loud.add_argument("-q", "--quiet", action="store_true", help="warnings only: no progress notes on stderr")
    loud.add_argument("-v", "--verbose", action="store_true", help="debug lines on stderr too")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    modules: dict[str, ModuleType] = {}
    args_in = sys.argv[1:] if argv is None else argv
    # A command named first needs only its own module: the others' imports are not paid for it.
    # `--help`, a typo or no command list them all.
    if args_in and args_in[0] in subcommands:
        subcommands = {args_in[0]: subcommands[args_in[0]]}
    for name, module_name in subcommands.items():
        module = _load(module_name)
        if isinstance(module, ConfigError):  # a missing extra: refused with its one line when named
            if args_in and args_in[0] == name:
                print(f"error: {module}", file=sys.stderr)
                return 2
            sub.add_parser(name, help=f"(not installed: {module})")
            continue
        modules[name] = module
        p = sub.add_parser(
            name,
            help=module.HELP,
            description=module.__doc__,
            formatter_class=argparse.RawDescriptionHelpFormatter,
            parents=[common],
        )
        module.add_arguments(p)
    args = parser.parse_args(argv)
    command = modules[args.command]
    # the command's own package logs its notes too (irdp-sim's pipelines, the viewer of `viz`)
    configure_logging(int(args.verbose) - int(args.quiet), packages=[command.__name__.split(".")[0]])
    return guarded(lambda: command.run(args))


def _load(module_name: str) -> ModuleType | ConfigError:
    """The command's module, or the one-line error naming the extra its missing dependency is in."""
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        missing = missing_extra(err)
        if missing is None:
            raise
        return missing


def missing_extra(err: ModuleNotFoundError) -> ConfigError | None:
    """A missing third-party package that an install extra brings, as the line that says which."""
    top = (err.name or "").split(".")[0]
    if top not in EXTRA_OF:
        return None
    return ConfigError(f"this command needs {top}: pip install 'irdp[{EXTRA_OF[top]}]'")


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
    except ModuleNotFoundError as err:  # an optional dependency imported where it is first needed
        missing = missing_extra(err)
        if missing is None:
            raise
        print(f"error: {missing}", file=sys.stderr)
        return 2


def _silence_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush does not raise again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
