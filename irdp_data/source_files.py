"""What may be read as a recording: regular files, and folders, walked without looping.

A FIFO, a device (`/dev/zero`, `/dev/urandom`) or a socket is never opened: reading one blocks
or never ends. Folders are walked with every directory visited once (by device and inode), so
a symlink cycle ends the walk instead of growing it. Light to import (no reader libraries).
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from irdp_data.errors import InputError

__all__ = ["file_kind", "check_source", "DirectoryWalk"]

_KINDS = {
    stat.S_IFIFO: "a FIFO",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFSOCK: "a socket",
}


def file_kind(path: Path) -> str:
    """ "file", "dir", or what else it is ("a FIFO", "a character device", "a symlink loop", ...)."""
    try:
        mode = os.stat(path).st_mode  # follows symlinks
    except FileNotFoundError:
        return "missing"
    except OSError as err:  # ELOOP: a symlink cycle; EACCES
        return "a symlink loop" if err.errno == errno.ELOOP else f"unreadable ({err.strerror})"
    if stat.S_ISREG(mode):
        return "file"
    if stat.S_ISDIR(mode):
        return "dir"
    return _KINDS.get(stat.S_IFMT(mode), "not a regular file")


def check_source(path: Path) -> None:
    """Refuse (InputError naming the path) what is neither a regular file nor a folder, and a
    ROS 2 bag folder holding anything but regular files and folders (a FIFO as its storage)."""
    kind = file_kind(path)
    if kind == "missing":
        raise InputError("no such file or directory", file=path)
    if kind not in ("file", "dir"):
        raise InputError(f"{kind}, not a regular file: only regular files are read", file=path)
    if kind == "dir" and file_kind(path / "metadata.yaml") == "file":
        for entry in sorted(path.iterdir()):
            inner = file_kind(entry)
            if inner not in ("file", "dir"):
                raise InputError(f"the bag holds {entry.name}, {inner}: only regular files are read", file=path)


class DirectoryWalk:
    """Remembers the directories a walk has entered, so none is entered twice."""

    def __init__(self) -> None:
        self._seen: set[tuple[int, int]] = set()

    def enter(self, folder: Path) -> bool:
        """True the first time `folder` (after symlinks) is entered; False on a cycle or repeat."""
        try:
            st = os.stat(folder)
        except OSError:
            return False
        key = (st.st_dev, st.st_ino)
        if key in self._seen:
            return False
        self._seen.add(key)
        return True
