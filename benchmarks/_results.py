"""Write a benchmark's latest table into benchmarks/RESULTS.md (not a benchmark itself).

Each benchmark owns one section `## NAME`; a new run replaces that section in place and leaves
the others as they are, so the file always holds the latest figure of every benchmark, each
with the date, the machine, the load and the command that produced it.

    from _results import markdown_table, write_section
    write_section("readers", markdown_table(["topics", "us/msg"], rows), load_before=load0)

`IRDP_RESULTS_MD=path` writes somewhere else (tests, or a run you do not want recorded).
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import shlex
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS_MD = Path(__file__).resolve().with_name("RESULTS.md")
HEADER = (
    "# Benchmark results\n\n"
    "The latest run of each benchmark in `benchmarks/`, written by the benchmark itself "
    "(`benchmarks/_results.py`). Each section says when, on which machine, under which load and "
    "with which command it was measured; ratios are against a baseline measured in the same run.\n"
)


def cpu_model() -> str:
    """The CPU's marketing name (Linux /proc/cpuinfo), else what `platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def machine(device: str | None = None) -> str:
    """One line naming the machine: OS/arch, core count, CPU model, and an accelerator if given."""
    text = f"{platform.platform()}, {os.cpu_count()} cores, {cpu_model()}"
    return f"{text}, {device}" if device else text


def invoked_command(args: Sequence[str] | None = None) -> str:
    """The command line that ran this process, with the script path relative to the repository
    (and `args` shown as its arguments, if given)."""
    script = Path(sys.argv[0]).resolve()
    try:
        shown = str(script.relative_to(REPO))
    except ValueError:
        shown = script.name
    return shlex.join(["python", shown, *(sys.argv[1:] if args is None else args)])


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A GitHub markdown table; cells are str()-ed, so format numbers before passing them."""
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for row in rows:
        if len(row) != len(header):  # a shifted row would put numbers under the wrong heading
            raise ValueError(f"table row has {len(row)} cells for {len(header)} columns: {row!r}")
        lines.append("| " + " | ".join(str(c) for c in row) + " |")
    return "\n".join(lines)


def render_section(
    name: str, body: str, *, command: str, device: str | None, load_before: float | None, now: dt.datetime
) -> str:
    load_after = os.getloadavg()[0]
    load = f"{load_before:.1f} -> {load_after:.1f}" if load_before is not None else f"{load_after:.1f}"
    return (
        f"## {name}\n\n"
        f"Measured {now:%Y-%m-%d %H:%M} UTC on {machine(device)}; load average {load}.\n"
        f"Command: `{command}`\n\n{body.strip()}\n"
    )


def replace_section(text: str, name: str, section: str) -> str:
    """`text` with its `## name` section (up to the next `## ` heading) replaced, or appended."""
    lines = text.splitlines(keepends=True)
    heading = f"## {name}"
    start = next((i for i, line in enumerate(lines) if line.rstrip() == heading), None)
    if start is None:
        return text.rstrip("\n") + "\n\n" + section
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    tail = "".join(lines[end:])
    return "".join(lines[:start]) + section + ("\n" + tail if tail else "")


def write_section(
    name: str,
    body: str,
    *,
    command: str | None = None,
    device: str | None = None,
    load_before: float | None = None,
    path: Path | None = None,
) -> Path:
    """Replace the section `## name` of the results file with `body`, stamped; returns the file."""
    target = Path(path or os.environ.get("IRDP_RESULTS_MD") or RESULTS_MD)
    now = dt.datetime.now(dt.UTC)
    section = render_section(
        name, body, command=command or invoked_command(), device=device, load_before=load_before, now=now
    )
    old = target.read_text() if target.exists() else HEADER
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_text(replace_section(old, name, section))
    os.replace(tmp, target)  # a reader never sees half a file
    print(f"wrote section '{name}' of {target}")
    return target
