"""What a policy hands a runner: a decoded action chunk, and the wrench rows that go with its rows.

Time indexing of a chunk: row j of a chunk is the pose target for grid step t - h_o + 1 + j, t
being the last observed step; row h_o - 1 is "now" and row h_o the next 10 Hz step. The dataset's
actions are recorded TCP poses, so executing row h_o - 1 re-commands the current pose; closed-loop
runners therefore usually execute row h_o - 1 + l with latency l >= 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ActionChunk", "chunk_wrench_rows"]


def chunk_wrench_rows(history: list[np.ndarray], t_index: int, n_obs_steps: int, length: int, lag: int) -> np.ndarray:
    """Wrench rows for the first `length` rows of a chunk whose newest slow observation is step
    `t_index`: steps t - h_o + 1 - lag .. t - h_o + length - lag (`window.fast_lag_steps`), steps
    before the episode repeating its first row (the dataset's edge padding) and steps not
    observed yet holding the newest observed row (none when lag >= latency)."""
    first = t_index - n_obs_steps + 1 - lag
    idx = np.clip(np.arange(first, first + length), 0, len(history) - 1)
    return np.stack([history[j] for j in idx])


@dataclass
class ActionChunk:
    """A decoded chunk (L rows): absolute TCP targets and, when trained with them, the auxiliary outputs."""

    pos_m: np.ndarray  # (L, 3) world TCP position targets
    quat_xyzw: np.ndarray  # (L, 4) world TCP orientation targets
    raw: np.ndarray  # (L, A) the unnormalised augmented action as the model predicts it
    virtual_target_m: np.ndarray | None = None  # (L, 3) world x_vt (aux_target == "virtual_target")
    stiffness_n_per_m: np.ndarray | None = None  # (L,) k_adp
    wrench: np.ndarray | None = None  # (L, 6) predicted wrench (aux_target == "force")
