"""Success rules fire on scripted successes and not on scripted failures; the teacher respects box_flip's limit."""

import json

import numpy as np
import pytest

from pipelines.sim.env import make_env
from pipelines.sim.tasks import TASK_NAMES, get_task
from pipelines.sim.tasks.box_flip import FORCE_LIMIT_N


def _run_teacher(env, seed):
    obs = env.reset(seed)
    teacher = env.task.make_teacher(env)
    max_force = 0.0
    while True:
        res = env.step(*teacher.act(obs))
        obs, max_force = res.obs, max(max_force, res.max_force_n)
        if res.done:
            return res, max_force


@pytest.mark.parametrize("task", TASK_NAMES)
def test_teacher_succeeds(task):
    env = make_env(task, seed=0, image_size=(32, 32))
    res, _ = _run_teacher(env, 11)
    assert res.success and not res.failure, res.reason
    assert 1.0 < env.t_ns / 1e9 < env.task.max_duration_s


def test_box_flip_teacher_stays_under_the_force_limit():
    env = make_env("box_flip", seed=0, image_size=(32, 32))
    for seed in (21, 22, 23):
        res, max_force = _run_teacher(env, seed)
        assert res.success, res.reason
        assert 3.0 < max_force < FORCE_LIMIT_N  # a real push, below the limit


def test_box_flip_crushing_the_box_fails_at_the_limit():
    """Pressing down hard on the flat box (what a force-blind policy does) ends the episode as a failure."""
    env = make_env("box_flip", seed=0, image_size=(32, 32))
    obs = env.reset(5)
    box = env.model.body("box").id
    top = env.data.xpos[box] + env.data.xmat[box].reshape(3, 3) @ np.array([-0.05, 0.0, 0.03])
    quat = obs.tcp_quat_xyzw
    for z in np.linspace(top[2] + 0.03, top[2] - 0.04, 30):
        res = env.step(np.array([top[0], top[1], z]), quat)
        if res.done:
            break
    assert res.failure and not res.success
    assert "contact force" in res.reason and res.max_force_n > FORCE_LIMIT_N


def test_switch_pressed_below_threshold_stays_off():
    env = make_env("switch_toggle", seed=0, image_size=(32, 32))
    obs = env.reset(7)
    threshold = env.params["threshold_n"]
    press = env.task.press_point(env)
    quat = obs.tcp_quat_xyzw
    # Press with about half the threshold: the detent must hold, the rule must not fire.
    from pipelines.sim.scene import FINGER_STIFFNESS_N_PER_M, TIP_RADIUS_M

    depth = 0.5 * threshold / FINGER_STIFFNESS_N_PER_M
    for z in np.linspace(press[2] + 0.03, press[2] + TIP_RADIUS_M - depth, 15):
        res = env.step(np.array([press[0], press[1], z]), quat)
    for _ in range(10):
        res = env.step(res.cmd_pos_m, quat)
    assert 0.3 * threshold < res.max_force_n < threshold
    assert not env.task.triggered and not res.success
    while not res.done:
        res = env.step(res.cmd_pos_m + np.array([0, 0, 0.01]), quat)  # lift off, switch still OFF
    assert res.failure and "time limit" in res.reason


def test_hole_insert_without_correction_does_not_succeed():
    """Pressing straight down at the (wrong) estimate with a stiff-enough push never counts as inserted."""
    env = make_env("hole_insert", seed=0, image_size=(32, 32))
    obs = env.reset(3)
    p = env.params
    # Land squarely on the rim: 6 mm off (more than the 5.5 mm half width) towards +x.
    target = np.array([p["hole_x_m"] + 0.0075, p["hole_y_m"], 0.05])
    for _ in range(5):
        res = env.step(target, obs.tcp_quat_xyzw)
    for z in np.linspace(0.05, 0.02, 10):
        res = env.step(np.array([target[0], target[1], z]), obs.tcp_quat_xyzw)
    assert res.max_force_n > 1.0 and not res.success and not res.done
    assert env.task.tip_pos(env)[2] > 0.02  # resting on the plate


def test_unknown_task_is_a_config_error():
    from irdp_data.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown task 'nope'"):
        get_task("nope")


PERTURBED_TASKS = TASK_NAMES


@pytest.mark.parametrize("task", PERTURBED_TASKS)
def test_perturbed_teacher_recovers_and_logs_what_it_injected(task):
    from pipelines.sim.tasks.perturb import PERTURB_KINDS, PerturbConfig

    env = make_env(task, seed=0, image_size=(32, 32))
    env.teacher_perturb = PerturbConfig(prob=1.0)
    happened = 0
    for seed in (31, 32, 33):
        res, max_force = _run_teacher(env, seed)
        assert res.success, f"seed {seed}: {res.reason}"
        assert max_force < env.task.force_limit_n
        assert len(env.injected) == len(PERTURB_KINDS[task])  # prob 1: every kind
        for d in env.injected:
            if d["t_start_s"] is None:  # its moment never came (the tip dropped in before that touch)
                continue
            happened += 1
            if "sigma_mm" in d:  # a wobble: it ran through the push
                assert d["rms_mm"] > 0.2 * d["sigma_mm"] > 0.2, d
                continue
            assert d["noticed"] in ("felt", "seen"), d  # the teacher corrected it
            assert d["reached_mm"] > 0.3 * d["size_mm"] > 0.3
    assert happened >= 2


def test_hole_touch_off_lands_the_first_touch_further_off_and_recovers():
    """touch_off moves the first touch by its logged size from the estimate; the teacher still inserts."""
    from pipelines.sim.tasks.perturb import PerturbConfig

    env = make_env("hole_insert", seed=0, image_size=(32, 32))
    env.teacher_perturb = PerturbConfig(prob=1.0, kinds=("touch_off",))
    measured = 0
    for seed in (41, 42, 43, 44):
        obs = env.reset(seed)
        teacher = env.task.make_teacher(env)
        first_touch_xy = None
        while True:
            res = env.step(*teacher.act(obs))
            obs = res.obs
            if first_touch_xy is None and teacher.phase == "lift":  # the period it felt the first touch
                first_touch_xy = obs.tcp_pos_m[:2].copy()
            if res.done:
                break
        (drift,) = env.injected
        assert res.success, res.reason
        assert drift["kind"] == "touch_off" and drift["noticed"] == "felt", drift
        if first_touch_xy is not None:  # touched the plate before dropping in
            off_mm = 1000 * np.linalg.norm(first_touch_xy - teacher.estimate)
            assert abs(off_mm - drift["size_mm"]) < 1.5, (off_mm, drift)
            measured += 1
    assert measured >= 2


def test_recorded_poses_hold_the_drift(tmp_path):
    """The drift is in the recorded (measured) TCP pose, and it appears only after the drift starts."""
    from irdp_data.readers import open_recording
    from pipelines.sim.cli import main
    from pipelines.sim.record import TOPICS

    def poses(out, extra):
        rc = main(
            [
                "record",
                "--task",
                "box_flip",
                "--episodes",
                "1",
                "--seed",
                "8",
                "--out",
                str(out),
                "--image-size",
                "16x16",
                *extra,
            ]
        )
        assert rc == 0
        with open_recording(out / "box_flip_00008.mcap") as rec:
            msgs = list(rec.messages([TOPICS["pose"]]))
        t = [m.log_t_ns for m in msgs]
        p = [[m.msg.pose.position.x, m.msg.pose.position.y, m.msg.pose.position.z] for m in msgs]
        return np.asarray(t), np.asarray(p), json.loads((out / "summary.json").read_text())[0]

    t0, nominal, s0 = poses(tmp_path / "nominal", [])
    extra = ["--perturb", "1", "--perturb-scale", "1.5", "--perturb-kinds", "contact_off,low_follow"]
    t1, perturbed, s1 = poses(tmp_path / "perturbed", extra)
    assert s0["perturbations"] == [] and s1["success"]
    low = next(d for d in s1["perturbations"] if d["kind"] == "low_follow")
    n = min(len(nominal), len(perturbed))
    dev_mm = 1000 * np.linalg.norm(perturbed[:n] - nominal[:n], axis=1)
    assert dev_mm.max() > 0.8 * max(d["reached_mm"] for d in s1["perturbations"])
    # low_follow pushes world -z: after it starts the perturbed finger runs lower than anything contact_off explains
    off = next(d for d in s1["perturbations"] if d["kind"] == "contact_off")
    k = round((low["t_start_s"] + 0.3) * 500)
    assert low["reached_mm"] > 5.0 and off["noticed"] == "seen"
    assert np.isclose(t0[0], t1[0]) and (perturbed[k:n, 2] - nominal[k:n, 2]).min() < -0.004


def test_bad_perturb_options_are_one_line_errors(tmp_path, capsys):
    from pipelines.sim.cli import main

    assert main(["record", "--task", "box_flip", "--out", str(tmp_path / "out"), "--perturb-kinds", "press_on"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "box_flip has no press_on" in err
    assert main(["record", "--task", "box_flip", "--out", str(tmp_path / "out"), "--perturb", "1.5"]) == 2
    assert "--perturb: expected a probability" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
