"""What the user named -> the recordings to ingest: files, ROS 2 bag directories, folders, globs.

A folder that is not a ROS 2 bag (no metadata.yaml) stands for every recording inside it,
recursively, in sorted path order; a quoted glob ('demos/*.mcap', 'runs/**/*.bag') is expanded
the same way. Inside a folder, what is not a recording (the recorder's summary.json, a bag's
JSON sidecars, notes) is passed over with a note; a file named explicitly is always tried, so a
bad one still fails loudly.
"""

from __future__ import annotations

import glob
from pathlib import Path

from irdp_data.errors import MissingStreamError

__all__ = ["expand_inputs", "looks_like_recording"]

_MAGICS = (b"\x89MCAP", b"#ROSBAG V", b"SQLite format 3\x00")
_SUFFIXES = (".mcap", ".bag", ".db3")  # a file so named is tried even when it does not start like one


def looks_like_recording(path: Path) -> bool:
    """A ROS 2 bag directory, a file named like a recording, or one that starts like an MCAP or a
    ROS 1 bag."""
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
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


def _walk(folder: Path, notes: list[str]) -> list[Path]:
    found: list[Path] = []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith("."):
            continue  # hidden: editors' and the toolkit's own temporary folders
        if looks_like_recording(entry):
            found.append(entry)
        elif _is_sidecar(entry):
            continue  # a ROS 1 bag's metadata record (run.irdp_sim.json): read with the bag
        elif entry.is_dir():
            found += _walk(entry, notes)
        else:
            notes.append(f"{entry}: not a recording, passed over")
    return found


def expand_inputs(names: list[str]) -> tuple[list[str], list[str]]:
    """(recordings, notes) for the inputs as given, in order."""
    out: list[str] = []
    notes: list[str] = []
    for name in names:
        path = Path(name)
        if not path.exists() and glob.has_magic(name):
            matches = sorted(glob.glob(name, recursive=True))
            if not matches:
                raise MissingStreamError("no file matches this pattern", file=name)
            items = []
            for m in map(Path, matches):
                if any((parent / "metadata.yaml").is_file() for parent in m.parents):
                    continue  # a ROS 2 bag's own storage file: the bag directory is the recording
                if looks_like_recording(m):
                    items.append(m)
                elif m.is_dir():
                    items += _walk(m, notes)
                else:
                    notes.append(f"{m}: not a recording, passed over")
        elif path.is_dir() and not (path / "metadata.yaml").is_file():
            items = _walk(path, notes)
            if not items:
                notes.append(f"{path}: no recordings inside")
        else:
            items = [path]  # named explicitly: tried, and refused loudly if bad
        out += [str(item) for item in items]  # a repeat is the ingest's to skip (same sha256), and to say so
    return out, notes
