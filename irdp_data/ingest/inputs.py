"""What the user named -> the recordings to ingest: files, ROS 2 bag directories, folders, globs.

A folder that is not a ROS 2 bag (no metadata.yaml) stands for every recording inside it,
recursively, in sorted path order; a quoted glob ('demos/*.mcap', 'runs/**/*.bag') is expanded
the same way. Inside a folder, what is not a recording (the recorder's summary.json, a bag's
JSON sidecars, notes) is passed over with a note, and so is what is not a regular file (a FIFO,
a device) and a folder entered before (a symlink cycle); a file named explicitly is always tried,
so a bad one still fails loudly (the reader refuses a FIFO or a device without opening it).
"""

from __future__ import annotations

import glob
import os
from collections.abc import Iterable
from pathlib import Path

from irdp_data.errors import MissingStreamError
from irdp_data.source_files import DirectoryWalk, file_kind

__all__ = ["expand_inputs", "looks_like_recording"]

_MAGICS = (b"\x89MCAP", b"#ROSBAG V", b"SQLite format 3\x00")
_SUFFIXES = (".mcap", ".bag", ".db3")  # a file so named is tried even when it does not start like one


def looks_like_recording(path: Path) -> bool:
    """A ROS 2 bag directory, a file named like a recording, or one that starts like an MCAP or a
    ROS 1 bag. Only a regular file is opened to look."""
    kind = file_kind(path)
    if kind == "dir":
        return file_kind(path / "metadata.yaml") == "file"
    if kind != "file":
        return False
    if path.suffix in _SUFFIXES:
        return True
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError:
        return False
    return any(head.startswith(m) for m in _MAGICS) and (not head.startswith(b"SQLite") or path.suffix == ".db3")


def _is_sidecar(path: Path) -> bool:
    """`run.<name>.json` beside `run.bag` (irdp_data/readers/sidecars.py)."""
    stem = path.name.split(".", 1)[0]
    return path.suffix == ".json" and path.name.count(".") >= 2 and (path.parent / f"{stem}.bag").is_file()


def _walk(folder: Path, notes: list[str], walk: DirectoryWalk) -> list[Path]:
    if not walk.enter(folder):
        notes.append(f"{folder}: a folder read already (a symlink cycle or a second link to it), passed over")
        return []
    found: list[Path] = []
    for entry in sorted(folder.iterdir()):
        if not entry.name.startswith("."):  # hidden: editors' and the toolkit's own temporary folders
            found += _classify(entry, notes, walk)
    return found


def _classify(entry: Path, notes: list[str], walk: DirectoryWalk) -> list[Path]:
    """The recordings `entry` (inside a folder, or a glob's match) stands for; a note when none."""
    kind = file_kind(entry)
    if looks_like_recording(entry):
        return [entry]
    if _is_sidecar(entry):
        return []  # a ROS 1 bag's metadata record (run.irdp_sim.json): read with the bag
    if kind == "dir":
        return _walk(entry, notes, walk)
    if kind != "file":
        notes.append(f"{entry}: {kind}, not a regular file, passed over")
    else:
        notes.append(f"{entry}: not a recording, passed over")
    return []


def _matched(matches: Iterable[Path], notes: list[str], walk: DirectoryWalk) -> list[Path]:
    """A glob's matches -> recordings; a match reached again through a symlinked folder is dropped."""
    items: list[Path] = []
    seen: set[str] = set()
    for m in matches:
        real = os.path.realpath(m)
        if real in seen:
            continue
        seen.add(real)
        if any(file_kind(parent / "metadata.yaml") == "file" for parent in m.parents):
            continue  # a ROS 2 bag's own storage file: the bag directory is the recording
        items += _classify(m, notes, walk)
    return items


def _glob(pattern: str) -> list[Path]:
    """The pattern's matches in sorted order, hidden names left out (as the shell does). `**`
    does not descend into symlinked folders (pathlib's rule), so a symlink cycle cannot
    multiply the matches."""
    # `**` inside a name means `*` to glob; pathlib takes it only as a whole component
    parts = [part if part == "**" else part.replace("**", "*") for part in Path(pattern).parts]
    fixed = next(i for i, part in enumerate(parts) if glob.has_magic(part))
    root = Path(*parts[:fixed]) if fixed else Path()
    rest = "/".join(parts[fixed:])
    found = (m for m in root.glob(rest) if not any(p.startswith(".") for p in m.relative_to(root).parts))
    return sorted(found, key=str)


def expand_inputs(names: list[str]) -> tuple[list[str], list[str]]:
    """(recordings, notes) for the inputs as given, in order."""
    out: list[str] = []
    notes: list[str] = []
    for name in names:
        path = Path(name)
        walk = DirectoryWalk()  # within one name, a folder reached twice (a symlink cycle) is read once
        if not path.exists() and glob.has_magic(name):
            matches = _glob(name)
            if not matches:
                raise MissingStreamError("no file matches this pattern", file=name)
            items = _matched(matches, notes, walk)
        elif path.is_dir() and not (path / "metadata.yaml").is_file():
            items = _walk(path, notes, walk)
            if not items:
                notes.append(f"{path}: no recordings inside")
        else:
            items = [path]  # named explicitly: tried, and refused loudly if bad
        out += [str(item) for item in items]  # a repeat is the ingest's to skip (same sha256), and to say so
    return out, notes
