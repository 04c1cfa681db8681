"""The types the environment and the tasks share (the tasks see the environment only through `EnvState`).

Kept apart from `env.py` so that `env` imports `tasks` and `tasks` import these, never `env`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import mujoco
import numpy as np

__all__ = ["Observation", "StepResult", "EnvState"]


@dataclass
class Observation:
    t_ns: int
    rgb: np.ndarray
    tcp_pos_m: np.ndarray
    tcp_quat_xyzw: np.ndarray
    wrench_t_ns: np.ndarray
    wrench_tcp: np.ndarray


@dataclass
class StepResult:
    obs: Observation
    success: bool
    failure: bool
    done: bool
    reason: str
    pose_t_ns: np.ndarray
    pose_pos_m: np.ndarray
    pose_quat_xyzw: np.ndarray
    frames: list[tuple[int, np.ndarray]]
    cmd_pos_m: np.ndarray
    cmd_quat_xyzw: np.ndarray
    max_force_n: float


class EnvState(Protocol):
    """What a task and its teacher read from (and write to) the running environment."""

    model: mujoco.MjModel
    data: mujoco.MjData
    params: dict[str, float]
    t_ns: int
    last_obs: Observation
    teacher_rng: np.random.Generator
    perturb_rng: np.random.Generator
    injected: list[dict]

    @property
    def teacher_perturb(self) -> Any:  # a tasks.perturb.PerturbConfig
        ...

    def true_wrench_world(self) -> np.ndarray:
        """Noise-free (6,) contact wrench on the fingertip, world axes, torque about the TCP point."""
        ...
