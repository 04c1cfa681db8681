"""The scripted teachers succeed often enough to make a training set (>= 80 %, >= 95 % perturbed), box_flip under 14 N."""

import pytest

from pipelines.sim.env import make_env
from pipelines.sim.tasks import TASK_NAMES


@pytest.mark.slow
@pytest.mark.parametrize("task", TASK_NAMES)
def test_teacher_success_rate(task):
    env = make_env(task, seed=0, image_size=(32, 32))
    wins, peak = 0, 0.0
    for seed in range(200, 220):
        obs = env.reset(seed)
        teacher = env.task.make_teacher(env)
        while True:
            res = env.step(*teacher.act(obs))
            obs, peak = res.obs, max(peak, res.max_force_n)
            if res.done:
                break
        wins += res.success
    assert wins >= 16, f"{task}: {wins}/20"
    if task == "box_flip":
        assert peak < 14.0


@pytest.mark.slow
@pytest.mark.parametrize("task", TASK_NAMES)
def test_perturbed_teacher_success_rate(task):
    """With every injected error in every episode (--perturb 1) the teachers still succeed >= 95 %."""
    from pipelines.sim.tasks.perturb import PerturbConfig

    env = make_env(task, seed=0, image_size=(32, 32))
    env.teacher_perturb = PerturbConfig(prob=1.0)
    wins, noticed = 0, 0
    for seed in range(200, 220):
        obs = env.reset(seed)
        teacher = env.task.make_teacher(env)
        while True:
            res = env.step(*teacher.act(obs))
            obs = res.obs
            if res.done:
                break
        wins += res.success
        noticed += sum(d.get("noticed", "") != "" for d in env.injected)  # push_wobble is never seen
    assert wins >= 19, f"{task}: {wins}/20"
    assert noticed >= 15  # the drifts happened and the teacher corrected them
