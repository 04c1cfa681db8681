"""Private work folders and files beside a target, named after the process that owns them
(`<prefix>-<pid>-<random>`), so that a later run removes what a killed process left and never
what a live one is still writing."""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

__all__ = ["owned_name", "owner_pid", "alive", "remove_stale"]


def owned_name(parent: Path, prefix: str) -> Path:
    """A fresh path `<prefix>-<pid>-<random>` in `parent`, owned by this process."""
    return parent / f"{prefix}-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def owner_pid(name: str, prefix: str) -> int | None:
    """The pid in `name` (`<prefix>-<pid>-...`); None for a name without one (an older name)."""
    head = name[len(prefix) + 1 :].split("-", 1)[0] if name.startswith(prefix + "-") else ""
    return int(head) if head.isdigit() else None


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def remove_stale(parent: Path, prefix: str, owner: int | None = None) -> None:
    """Remove `<prefix>-*` in `parent`: those of the process `owner`, or with None those whose
    owner is gone (and names without an owner, which no live writer of this kind makes)."""
    for path in parent.glob(f"{_escape(prefix)}-*"):
        pid = owner_pid(path.name, prefix)
        if (pid != owner) if owner is not None else (pid is not None and alive(pid)):
            continue
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)


def _escape(text: str) -> str:
    """`text` as a literal glob pattern."""
    return "".join(f"[{c}]" if c in "*?[" else c for c in text)
