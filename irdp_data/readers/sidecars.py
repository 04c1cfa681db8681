"""Where a bag's metadata records live: JSON sidecars (MCAP files keep them inside).

A ROS 2 bag directory holds `<name>.json`; a ROS 1 `run.bag` has `run.<name>.json` beside it.
`RecordingWriter.write_metadata` writes them, the readers' `metadata` reads them.
"""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["sidecar_path", "read_sidecars"]


def sidecar_path(recording: str | Path, name: str) -> Path:
    recording = Path(recording)
    if recording.is_dir():
        return recording / f"{name}.json"
    return recording.with_name(f"{recording.stem}.{name}.json")


def read_sidecars(recording: Path) -> dict[str, dict[str, str]]:
    """Every sidecar of a bag, by record name; unreadable ones are skipped."""
    folder, pattern = (recording, "*.json") if recording.is_dir() else (recording.parent, f"{recording.stem}.*.json")
    found: dict[str, dict[str, str]] = {}
    for side in sorted(folder.glob(pattern)):
        if not side.is_file():  # a FIFO named like a sidecar would block the read
            continue
        name = side.name[:-5] if recording.is_dir() else side.name[len(recording.stem) + 1 : -5]
        try:
            values = json.loads(side.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(values, dict):
            found[name] = {str(k): str(v) for k, v in values.items()}
    return found
