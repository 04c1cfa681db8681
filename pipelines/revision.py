"""The git revision a result was computed at (recorded beside every reproduced table)."""

from __future__ import annotations

import subprocess

__all__ = ["git_revision"]


def git_revision() -> str:
    try:
        rev = subprocess.check_output(["git", "rev-parse", "HEAD"], text=True, stderr=subprocess.DEVNULL).strip()
        dirty = subprocess.call(["git", "diff", "--quiet", "HEAD"], stderr=subprocess.DEVNULL) != 0
        untracked = bool(subprocess.check_output(["git", "status", "--porcelain"], text=True).strip())
        return rev + (" (with uncommitted changes)" if dirty or untracked else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
