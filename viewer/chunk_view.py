"""The action chunks the training loader builds, drawn back in world coordinates (`viz --chunks`).

At each grid step t the loader (`irdp_model.windows.WindowDataset`) makes an augmented
action chunk over rows t-h_o+1 .. t-h_o+h_a: TCP poses relative to the TCP at t, and (with
aux_target "virtual_target") the virtual targets in the same frame plus k_adp. Mapping them back
through the TCP pose at t must land on the recorded path and targets; a loader or frame bug
shows up as a chunk drifting off the path. Needs torch (imported only here).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.compliance import StiffnessParams
from viewer import entities as ent
from viewer.series import stiffness_colors, time_indexes

__all__ = ["world_chunks", "log_action_chunks"]


def world_chunks(
    dataset_path: str | Path, episode_index: int, episode: Mapping[str, np.ndarray], cfg: Any
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Per step: chunk TCP positions (n, h_a, 3) [m] in world, and virtual targets (n, h_a, 3) + k_adp (n, h_a) when present."""
    from irdp_model.actions import point_to_absolute, pose_from_vector, to_absolute
    from irdp_model.windows import WindowDataset, action_layout

    cfg = replace(cfg, image_key="")  # low-dimensional parts only: no image decoding
    windows = WindowDataset(dataset_path, cfg, episodes=[episode_index], augment=False)
    action = windows.action.astype(np.float64)
    layout = action_layout(cfg)
    ref_pos = np.asarray(episode["tcp_pos"], np.float64)  # the window of step t is referenced to the TCP at t
    ref_quat = np.asarray(episode["tcp_quat"], np.float64)
    pos = np.empty(action.shape[:2] + (3,))
    targets = None if "virtual_target" not in layout else np.empty_like(pos)
    for t in range(len(action)):
        pose = action[t, :, layout["pose"]]
        if cfg.relative_actions:
            pos[t] = to_absolute(pose, ref_pos[t], ref_quat[t], cfg.rotation)[0]
        else:
            pos[t] = pose_from_vector(pose, cfg.rotation)[0]
        if targets is not None:
            vt = action[t, :, layout["virtual_target"]]
            targets[t] = point_to_absolute(vt, ref_pos[t], ref_quat[t]) if cfg.relative_actions else vt
    stiffness = action[:, :, layout["stiffness"].start] if targets is not None else None
    return pos, targets, stiffness


def log_action_chunks(
    rec: Any,
    dataset_path: str | Path,
    episode_index: int,
    episode: Mapping[str, np.ndarray],
    cfg: Any,
    params: StiffnessParams = StiffnessParams(),
) -> None:
    """One strip of h_a points per step (the pose chunk) and h_a target points coloured by the chunk's k_adp."""
    import rerun as rr

    from viewer.dataset_view import seconds_to_ns

    pos, targets, stiffness = world_chunks(dataset_path, episode_index, episode, cfg)
    n, h_a = pos.shape[:2]
    indexes = time_indexes(seconds_to_ns(episode["timestamp"]), np.arange(n))
    rec.log(ent.ACTION_CHUNK_TCP, rr.LineStrips3D.from_fields(colors=[(0, 200, 120)], radii=0.0012), static=True)
    rec.send_columns(ent.ACTION_CHUNK_TCP, indexes=indexes, columns=rr.LineStrips3D.columns(strips=pos))
    if targets is not None and stiffness is not None:
        colors = stiffness_colors(stiffness.reshape(-1), params)
        columns = rr.Points3D.columns(positions=targets.reshape(-1, 3), colors=colors).partition([h_a] * n)
        rec.log(ent.ACTION_CHUNK_TARGET, rr.Points3D.from_fields(radii=0.002), static=True)
        rec.send_columns(ent.ACTION_CHUNK_TARGET, indexes=indexes, columns=columns)
