"""The task registry: `get_task(name)` builds a fresh task object (tasks keep per-episode state)."""

from __future__ import annotations

from pipelines.sim.errors import UnknownTaskError, UnknownVariantError
from pipelines.sim.tasks.base import VARIANTS, Task, Teacher

__all__ = ["Task", "Teacher", "TASK_NAMES", "VARIANTS", "get_task"]

TASK_NAMES = ("box_flip", "switch_toggle", "hole_insert")


def get_task(name: str, variant: str = "nominal", planning: bool = False, plan_with: str = "nominal") -> Task:
    """`planning`: the blind teacher's world (hidden parameters at `plan_with` values; tasks/base.py)."""
    if variant not in VARIANTS:
        raise UnknownVariantError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
    if name == "box_flip":
        from pipelines.sim.tasks.box_flip import BoxFlip

        return BoxFlip(variant, planning, plan_with)
    if name == "switch_toggle":
        from pipelines.sim.tasks.switch_toggle import SwitchToggle

        return SwitchToggle(variant, planning, plan_with)
    if name == "hole_insert":
        from pipelines.sim.tasks.hole_insert import HoleInsert

        return HoleInsert(variant, planning, plan_with)
    raise UnknownTaskError(f"unknown task {name!r}; expected one of {', '.join(TASK_NAMES)}")
