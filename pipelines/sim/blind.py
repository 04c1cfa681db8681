"""The force-blind teacher: the task's own teacher with its force feedback switched off.

It plans from what the camera can see and the nominal parameters, then executes blind: the
task's teacher runs in a planning world (`get_task(..., planning=True)`: the same seed, so the
same visible scene, start pose and teacher variation, but every hidden parameter at its nominal
value), and the commands it gave there are replayed, one per control period, in the real world.
The replay never reads an observation; once the plan is used up it holds the last target.
"""

from __future__ import annotations

import numpy as np

from pipelines.sim.types import Observation

__all__ = ["BlindTeacher", "plan_commands"]


def plan_commands(planner, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The targets the task's teacher commands in `planner` (a SimEnv of a planning task) for `seed`."""
    obs = planner.reset(seed)
    teacher = planner.task.make_teacher(planner)
    plan: list[tuple[np.ndarray, np.ndarray]] = []
    while True:
        pos, quat = teacher.act(obs)
        plan.append((np.array(pos, float), np.array(quat, float)))
        res = planner.step(pos, quat)
        obs = res.obs
        if res.done:
            return plan


class BlindTeacher:
    """Replays a plan; `act` ignores what it is given (no force, no pose, no image)."""

    def __init__(self, plan: list[tuple[np.ndarray, np.ndarray]]) -> None:
        if not plan:
            raise ValueError("plan: expected at least one command, got none")
        self.plan, self.k = plan, 0

    def act(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        del obs  # blind by construction
        pos, quat = self.plan[min(self.k, len(self.plan) - 1)]
        self.k += 1
        return pos.copy(), quat.copy()
