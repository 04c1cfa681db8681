"""What every export shares: the action it derives, the episode's task string, and the output
folder built beside the target and moved into place only when complete."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.errors import DatasetError
from irdp_data.leftovers import owned_name, remove_stale

__all__ = ["ACTION_NAMES", "next_pose_action", "episode_task", "dataset_rate_hz", "staged_output"]

# action[t] = the TCP pose at row t+1 of the same episode (the last row repeats its own pose):
# the absolute next-step target pose diffusion_policy-style codebases train on.
ACTION_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw"]


def next_pose_action(tcp_pos_m: np.ndarray, tcp_quat_xyzw: np.ndarray, episode_ends: np.ndarray) -> np.ndarray:
    """(N, 7) float32 [tcp_pos, tcp_quat] of the next row within each episode; an episode's last
    row repeats its own pose (there is no next one to aim for)."""
    pose = np.concatenate([np.asarray(tcp_pos_m), np.asarray(tcp_quat_xyzw)], axis=1).astype(np.float32)
    nxt = np.arange(1, len(pose) + 1)
    last = np.asarray(episode_ends, dtype=np.int64) - 1
    nxt[last] = last
    return pose[nxt]


def episode_task(provenance: dict[str, Any], fallback: str) -> str:
    """The episode's task label where the provenance has one (`labels.task` or `task`), else `fallback`."""
    labels = provenance.get("labels")
    task = labels.get("task") if isinstance(labels, dict) else None
    task = task or provenance.get("task")
    return str(task) if task else fallback


def dataset_rate_hz(attrs: dict[str, Any], default: float = 10.0) -> float:
    """The grid rate the dataset was built at (its ingest configuration), `default` when unrecorded."""
    rate = (attrs.get("ingest_config") or {}).get("rate_hz")
    return float(rate) if rate else default


@contextlib.contextmanager
def staged_output(out: str | Path, overwrite: bool, source: str | Path) -> Iterator[Path]:
    """Yield a fresh folder beside `out`; on success it replaces `out`, on failure it is removed,
    so an interrupted export never leaves a half-written `out` (nor deletes the old one); what a
    killed export left beside `out` is removed by the next one.
    `out` may not be, contain or lie inside `source` (--overwrite would delete the source)."""
    out = Path(out)
    src, dst = Path(source).resolve(), out.resolve()
    if src == dst or src in dst.parents or dst in src.parents:
        raise DatasetError(f"{out}: the export may not overwrite or lie inside its source {source}")
    if out.exists() and not overwrite:
        raise DatasetError(f"{out}: already exists (pass --overwrite to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    for prefix in (f".{out.name}.tmp", f".{out.name}.old"):  # what killed exports left
        remove_stale(out.parent, prefix)
    stage = owned_name(out.parent, f".{out.name}.tmp")
    stage.mkdir()
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if out.exists():
        old = owned_name(out.parent, f".{out.name}.old")
        out.rename(old)
        stage.rename(out)
        shutil.rmtree(old) if old.is_dir() else old.unlink()
    else:
        stage.rename(out)
