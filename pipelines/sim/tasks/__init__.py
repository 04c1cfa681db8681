"""The task registry: `get_task(name)` builds a fresh task object (tasks keep per-episode state)."""

from __future__ import annotations

from pipelines.sim.errors import UnknownTaskError
from pipelines.sim.tasks.base import Task, Teacher

__all__ = ["Task", "Teacher", "TASK_NAMES", "get_task"]

TASK_NAMES = ("box_flip", "switch_toggle", "hole_insert")


def get_task(name: str) -> Task:
    if name == "box_flip":
        from pipelines.sim.tasks.box_flip import BoxFlip

        return BoxFlip()
    if name == "switch_toggle":
        from pipelines.sim.tasks.switch_toggle import SwitchToggle

        return SwitchToggle()
    if name == "hole_insert":
        from pipelines.sim.tasks.hole_insert import HoleInsert

        return HoleInsert()
    raise UnknownTaskError(f"unknown task {name!r}; expected one of {', '.join(TASK_NAMES)}")
