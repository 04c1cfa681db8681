"""Is a variant a task that needs force? The feedback teacher against the same teacher executed blind.

`check_seed` runs one seed twice in the variant's world: with the task's teacher (force
feedback) and with `blind.BlindTeacher` (planned in the nominal world, executed blind), both
under the same external push when `disturb` is given. No camera is rendered. `check_variant`
runs many seeds in parallel processes and summarises them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from pipelines.sim.blind import BlindTeacher, plan_commands
from pipelines.sim.disturb import DisturbanceConfig

__all__ = ["TrialResult", "run_teacher", "check_seed", "check_variant", "summarize"]

_ENVS: dict[tuple, Any] = {}  # per process: one environment per (task, variant, planning, disturb)


@dataclass(frozen=True)
class TrialResult:
    seed: int
    success: bool
    reason: str
    max_force_n: float
    duration_s: float
    disturbance: dict | None  # the push's log (when, where, how hard), None without one
    params: dict[str, float]  # the episode's parameters, hidden ones included


def _env(task: str, variant: str, plan_with: str | None, disturb: DisturbanceConfig | None):
    """The real world (`plan_with` None) or a blind teacher's planning world."""
    from pipelines.sim.env import SimEnv
    from pipelines.sim.tasks import get_task

    key = (task, variant, plan_with, disturb)
    if key not in _ENVS:
        world = get_task(task, variant, plan_with is not None, plan_with or "nominal")
        _ENVS[key] = SimEnv(world, image_size=(16, 16), render=False, disturb=disturb)
    return _ENVS[key]


def run_teacher(env, seed: int, teacher=None) -> TrialResult:
    """One episode of `env` with `teacher` (default: the task's force-feedback teacher)."""
    obs = env.reset(seed)
    teacher = teacher if teacher is not None else env.task.make_teacher(env)
    peak = 0.0
    while True:
        res = env.step(*teacher.act(obs))
        obs, peak = res.obs, max(peak, res.max_force_n)
        if res.done:
            break
    push = None if env.disturbance is None else env.disturbance.log()
    return TrialResult(int(seed), bool(res.success), res.reason, round(peak, 3), env.t_ns / 1e9, push, dict(env.params))


def check_seed(
    task: str, variant: str, seed: int, disturb: DisturbanceConfig | None = None, plan_with: str = "nominal"
) -> dict:
    """{seed, feedback: TrialResult fields, blind: TrialResult fields} for one seed."""
    from dataclasses import asdict

    feedback = run_teacher(_env(task, variant, None, disturb), seed)
    plan = plan_commands(_env(task, variant, plan_with, None), seed)  # the plan knows nothing of the push
    blind = run_teacher(_env(task, variant, None, disturb), seed, BlindTeacher(plan))
    return {"seed": int(seed), "feedback": asdict(feedback), "blind": asdict(blind)}


def summarize(task: str, variant: str, trials: list[dict], disturb: bool, plan_with: str = "nominal") -> dict:
    n = len(trials)
    return {
        "task": task,
        "variant": variant,
        "disturb": disturb,
        "plan_with": plan_with,
        "seeds": [trials[0]["seed"], trials[-1]["seed"]] if trials else [],
        "feedback_success_rate": sum(t["feedback"]["success"] for t in trials) / max(n, 1),
        "blind_success_rate": sum(t["blind"]["success"] for t in trials) / max(n, 1),
        "trials": n,
        "per_trial": trials,
    }


def check_variant(
    task: str,
    variant: str,
    seeds: list[int],
    jobs: int = 1,
    disturb: DisturbanceConfig | None = None,
    progress: bool = True,
    plan_with: str = "nominal",
) -> dict:
    """Both teachers on every seed (`jobs` processes, at most one per core); see `summarize`.

    `plan_with` "middle" plans the blind teacher at the hard variant's expected hidden values
    instead of the nominal ones (tasks/base.py).
    """
    from tqdm import tqdm

    jobs = max(1, min(jobs, os.cpu_count() or 1, len(seeds)))
    bar = tqdm(total=len(seeds), unit="seed", desc=f"check {task} {variant}", disable=not progress)
    trials: list[dict] = []
    if jobs == 1:
        for s in seeds:
            trials.append(check_seed(task, variant, s, disturb, plan_with))
            _tick(bar, trials)
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # fork: nothing renders, so no GL context is shared, and workers start without re-importing
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("fork")) as pool:
            futures = [pool.submit(check_seed, task, variant, s, disturb, plan_with) for s in seeds]
            for fut in as_completed(futures):
                trials.append(fut.result())
                _tick(bar, trials)
    bar.close()
    trials.sort(key=lambda t: t["seed"])
    return summarize(task, variant, trials, disturb is not None, plan_with)


def _tick(bar, trials: list[dict]) -> None:
    bar.update(1)
    fb = sum(t["feedback"]["success"] for t in trials)
    bl = sum(t["blind"]["success"] for t in trials)
    bar.set_postfix(feedback=f"{fb}/{len(trials)}", blind=f"{bl}/{len(trials)}")
