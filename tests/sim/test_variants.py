"""Hard variants, the blind teacher, external pushes and `irdp-sim check-variant`."""

import hashlib
import json

import numpy as np
import pytest

from pipelines.sim.blind import BlindTeacher, plan_commands
from pipelines.sim.check import check_variant, run_teacher
from pipelines.sim.cli import main
from pipelines.sim.disturb import DisturbanceConfig
from pipelines.sim.env import SimEnv, make_env
from pipelines.sim.tasks import TASK_NAMES, get_task
from pipelines.sim.tasks.perturb import PerturbConfig
from pipelines.sim.types import Observation


def nominal_digest(task: str, seed: int, steps: int = 40, variant: str = "nominal", kinds: str = "") -> str:
    """sha256 of a teacher run: parameters, commands, TCP pose and wrench (rounded to 1e-6).

    `kinds`: injected teacher errors, each in the episode (the reproduction's recordings inject some)."""
    env = make_env(task, seed=seed, image_size=(32, 32), variant=variant)
    if kinds:
        env.teacher_perturb = PerturbConfig(1.0, kinds=tuple(kinds.split(",")))
    obs = env.reset(seed)
    teacher = env.task.make_teacher(env)
    h = hashlib.sha256(repr(sorted(env.params.items())).encode())
    for _ in range(steps):
        res = env.step(*teacher.act(obs))
        obs = res.obs
        for a in (res.cmd_pos_m, res.pose_pos_m, res.pose_quat_xyzw, obs.wrench_tcp):
            h.update(np.round(np.asarray(a, float), 6).tobytes())
        if res.done:
            break
    env.close()
    return h.hexdigest()[:16]


# Computed with the code before the variants existed: the nominal task must not move by a bit.
NOMINAL_DIGESTS = {
    ("box_flip", 3): "c702e6da460cd1d7",
    ("box_flip", 900001): "4a72f4e1b24161b5",
    ("switch_toggle", 3): "56a83ce8f3d603e5",
    ("switch_toggle", 900001): "0fa3a49691bc5f49",
    ("hole_insert", 3): "c6871f5965916566",
    ("hole_insert", 900001): "16a3943bf22a455d",
}


@pytest.mark.parametrize(("task", "seed"), sorted(NOMINAL_DIGESTS))
def test_nominal_variant_is_unchanged(task, seed):
    assert nominal_digest(task, seed) == NOMINAL_DIGESTS[(task, seed)]


# Runs a trained policy's recordings or evaluations already depend on (computed before the switch's
# hard variant changed): the nominal switch with its injected over-press, and the hard hole_insert.
FROZEN_DIGESTS = {
    ("switch_toggle", "nominal", "overpress", 3): "5e4b3982749fbdaa",
    ("switch_toggle", "nominal", "overpress", 900001): "4285d74cd19b8cea",
    ("hole_insert", "hard", "", 900001): "4292f63fb1ebd9c0",
    ("hole_insert", "hard", "touch_off", 900002): "46ca9fae22bc9602",
}


@pytest.mark.parametrize(("task", "variant", "kinds", "seed"), sorted(FROZEN_DIGESTS))
def test_frozen_runs_are_unchanged(task, variant, kinds, seed):
    digest = nominal_digest(task, seed, steps=150, variant=variant, kinds=kinds)
    assert digest == FROZEN_DIGESTS[(task, variant, kinds, seed)]


@pytest.mark.parametrize("task", TASK_NAMES)
def test_hard_variant_draws_hidden_parameters_per_seed(task):
    hard = make_env(task, variant="hard", render=False)
    nominal = make_env(task, render=False)
    ranges = hard.task.hard_ranges
    drawn = []
    for seed in (900000, 900001, 900002):
        hard.reset(seed)
        nominal.reset(seed)
        drawn.append({k: hard.params[k] for k in ranges})
        for k, (lo, hi) in ranges.items():
            assert lo <= hard.params[k] <= hi
        visible = {k: v for k, v in nominal.params.items() if k.startswith(("tcp_", "box_y", "box_yaw", "switch_"))}
        assert visible == {k: hard.params[k] for k in visible}  # the same seed, the same visible scene
    for k in ranges:
        assert len({d[k] for d in drawn}) == 3, k  # a new draw per seed


@pytest.mark.parametrize("task", TASK_NAMES)
def test_hidden_parameters_leave_the_camera_unchanged(task):
    """The hard world and its planning twin differ only in hidden parameters: identical frames."""
    seed = 900003
    real = SimEnv(get_task(task, "hard"), image_size=(48, 48))
    twin = SimEnv(get_task(task, "hard", planning=True), image_size=(48, 48))
    obs_r, obs_t = real.reset(seed), twin.reset(seed)
    hidden = real.task.hard_ranges
    assert any(real.params[k] != twin.params[k] for k in hidden)
    np.testing.assert_array_equal(obs_r.rgb, obs_t.rgb)
    for k in range(5):  # the same free-space motion (no contact yet) renders the same frames
        target = obs_r.tcp_pos_m + np.array([0.004, 0.002, -0.004]) * (k + 1)
        res_r, res_t = real.step(target, obs_r.tcp_quat_xyzw), twin.step(target, obs_t.tcp_quat_xyzw)
        # A heavier box settles sub-micrometres deeper on the table: one grey level in a pixel or two.
        diff = np.abs(res_r.obs.rgb.astype(int) - res_t.obs.rgb)
        assert diff.max() <= 1 and (diff > 0).mean() < 1e-3
    assert real.model.nbody == twin.model.nbody


@pytest.mark.parametrize("plan_with", ["nominal", "middle"])
def test_planning_world_holds_the_plan_values(plan_with):
    """The blind teacher's world: the same visible draws, hidden parameters at nominal or mean values."""
    from pipelines.sim.tasks import switch_toggle

    real = SimEnv(get_task("switch_toggle", "hard"), render=False)
    twin = SimEnv(get_task("switch_toggle", "hard", planning=True, plan_with=plan_with), render=False)
    real.reset(900006), twin.reset(900006)
    values = switch_toggle.NOMINAL_HIDDEN if plan_with == "nominal" else switch_toggle.MIDDLE_HIDDEN
    assert {k: twin.params[k] for k in values} == values
    assert (
        twin.params["switch_x_m"] == real.params["switch_x_m"]
        and twin.params["threshold_n"] != real.params["threshold_n"]
    )
    with pytest.raises(ValueError, match="plan_with"):
        get_task("switch_toggle", "hard", planning=True, plan_with="mean")


def test_hard_switch_breaks_when_pressed_past_its_snap():
    """A weak hard switch (4.6 N): the feedback teacher stops at the snap; a press planned for the hard
    variant's middle detent drives on into the latched rocker and breaks it; the nominal plan fits it."""
    seed = 900096
    real = SimEnv(get_task("switch_toggle", "hard"), render=False)
    feedback = run_teacher(real, seed)
    assert feedback.success and feedback.params["threshold_n"] < 5.0
    for plan_with, breaks in (("middle", True), ("nominal", False)):
        plan = plan_commands(SimEnv(get_task("switch_toggle", "hard", True, plan_with), render=False), seed)
        blind = run_teacher(real, seed, BlindTeacher(plan))
        assert blind.success is not breaks, (plan_with, blind.reason)
        if breaks:
            assert blind.reason.startswith("switch over-pressed: ")
            force, snap = (float(blind.reason.split()[i]) for i in (2, 6))
            assert force > snap + 2.0 - 0.1 and snap == pytest.approx(
                real.task.snap_force_n, abs=0.05
            )  # 0.1 N: rounding


def test_hard_switch_over_press_error_is_recovered():
    """The injected over-press in a hard demonstration lets off near the felt snap, under its allowance."""
    env = make_env("switch_toggle", variant="hard", render=False)
    env.teacher_perturb = PerturbConfig(1.0, kinds=("overpress",))
    result = run_teacher(env, 900096)
    (over,) = env.injected
    assert result.success, result.reason
    assert over["noticed"] == "felt" and over["reached_mm"] > 1.0
    assert over["feel_n"] < env.task.snap_force_n < 9.0  # the nominal 9-12 N let-off would have broken it


def test_hole_bore_is_hidden_but_collides():
    """hole_insert hard: the rendered plate is where the teacher's estimate is; the colliding bore is off."""
    env = make_env("hole_insert", variant="hard", render=False)
    env.reset(900004)
    p = env.params
    seen = env.model.body_pos[env.model.body("plate_visual").id][:2]
    bore = env.model.body_pos[env.model.body("plate").id][:2]
    np.testing.assert_allclose(seen, [p["hole_x_m"] + p["estimate_error_x_m"], p["hole_y_m"] + p["estimate_error_y_m"]])
    assert 0.003 <= np.linalg.norm(bore - seen) <= 0.0055
    assert np.all(env.model.geom_rgba[env.model.geom("plate0").id][3] == 0.0)
    assert env.model.geom_contype[env.model.geom("plate_visual0").id] == 0


def _blank(obs: Observation) -> Observation:
    nan = np.full_like(obs.wrench_tcp, np.nan)
    return Observation(
        obs.t_ns, np.zeros((0, 0, 3), np.uint8), obs.tcp_pos_m * np.nan, obs.tcp_quat_xyzw, obs.wrench_t_ns, nan
    )


def test_blind_teacher_reads_no_force():
    """Its commands are the plan whatever it is given; the feedback teacher given no force behaves otherwise."""
    seed = 900001  # a stiff detent (13.9 N): the feedback teacher presses on past the plan
    plan = plan_commands(SimEnv(get_task("switch_toggle", "hard", planning=True), render=False), seed)
    env = make_env("switch_toggle", variant="hard", render=False)
    obs = env.reset(seed)
    blind = BlindTeacher(plan)
    for k in range(len(plan) + 3):
        pos, quat = blind.act(_blank(obs))
        np.testing.assert_array_equal(pos, plan[min(k, len(plan) - 1)][0])
        if not env.done:
            obs = env.step(pos, quat).obs
    # The same seed with force (the feedback teacher) sees the real detent and commands otherwise.
    fb_env = make_env("switch_toggle", variant="hard", render=False)
    obs = fb_env.reset(seed)
    teacher, cmds = fb_env.task.make_teacher(fb_env), []
    while not fb_env.done:
        cmds.append(teacher.act(obs)[0])
        obs = fb_env.step(cmds[-1], plan[0][1]).obs
    assert len(cmds) != len(plan) or not np.allclose(cmds, [p for p, _ in plan])


def test_disturbance_acts_at_its_logged_time():
    """A push on the tool: the wrist sensor reads it from the logged start, for the logged duration, not before."""
    cfg = DisturbanceConfig(targets=("tool",), force_n=(3.0, 3.0), start_s=(0.3, 0.6))
    pushed = make_env("hole_insert", render=False, disturb=cfg)
    calm = make_env("hole_insert", render=False)
    obs_p, obs_c = pushed.reset(11), calm.reset(11)
    t_s, felt = [], []
    for _ in range(10):  # hold still in free space for 1 s
        a = pushed.step(obs_p.tcp_pos_m, obs_p.tcp_quat_xyzw)
        b = calm.step(obs_c.tcp_pos_m, obs_c.tcp_quat_xyzw)
        t_s += list(a.obs.wrench_t_ns / 1e9)
        felt += list(np.abs(a.obs.wrench_tcp[:, :3] - b.obs.wrench_tcp[:, :3]).max(axis=1) > 1.0)
    log = pushed.disturbance.log()
    assert log["target"] == "tool" and log["force_n"] == pytest.approx(3.0)
    t0, t1 = log["applied_from_s"], log["applied_to_s"]
    assert t0 == pytest.approx(log["start_s"], abs=0.002) and t1 - t0 == pytest.approx(log["duration_s"], abs=0.004)
    felt_s = np.array(t_s)[np.array(felt)]  # sensor stamps are the ends of the physics steps
    assert felt_s.min() == pytest.approx(t0 + 0.002, abs=1e-9) and felt_s.max() == pytest.approx(t1 + 0.002, abs=1e-9)
    assert np.all(pushed.data.xfrc_applied[pushed.model.body("finger").id] == 0.0)  # off again after the window


def test_disturbances_are_drawn_per_seed_and_leave_the_scene():
    env = make_env("box_flip", render=False, disturb=DisturbanceConfig())
    logs, params = [], []
    for seed in (1, 2, 3):
        env.reset(seed)
        logs.append(env.disturbance.log())
        params.append(dict(env.params))
    assert len({json.dumps(d, sort_keys=True) for d in logs}) == 3
    plain = make_env("box_flip", render=False)
    plain.reset(3)
    assert plain.params == params[-1]  # the push has a random stream of its own


def test_check_variant_json_prints_the_three_keys(capsys):
    rc = main(["check-variant", "--task", "switch_toggle", "--seeds", "900000-900001", "--json", "--jobs", "1"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert {"feedback_success_rate", "blind_success_rate", "trials"} <= set(out)
    assert out["trials"] == 2 and 0.0 <= out["blind_success_rate"] <= out["feedback_success_rate"] <= 1.0
    assert [t["seed"] for t in out["per_trial"]] == [900000, 900001]


def test_check_variant_disturbed_logs_each_push(capsys):
    assert main(["check-variant", "--task", "hole_insert", "--seeds", "7", "--json", "--jobs", "1", "--disturb"]) == 0
    trial = json.loads(capsys.readouterr().out)["per_trial"][0]
    for who in ("feedback", "blind"):
        push = trial[who]["disturbance"]
        assert push["target"] == "tool" and push["force_n"] > 0  # hole_insert's plate is fixed: the tool is pushed


def test_check_variant_bad_arguments_are_one_line_errors(capsys):
    assert main(["check-variant", "--task", "box_flip", "--seeds", "9-3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--seeds" in err
    assert main(["check-variant", "--task", "nope", "--seeds", "1-2"]) == 2
    assert "unknown task 'nope'" in capsys.readouterr().err


def test_tasks_do_not_import_the_environment():
    import grimp

    graph = grimp.build_graph("pipelines")
    assert not graph.chain_exists("pipelines.sim.tasks", "pipelines.sim.env", as_packages=True)


# The hard box has no failure for a push too hard or too far, so a plan at its middle values passes
# (docs/sim.md, "What the check does not yet show"); the case stays in view as a strict xfail.
_BOX_MIDDLE = pytest.param(
    "box_flip", "middle", marks=pytest.mark.xfail(strict=True, reason="the middle plan pushes through every box")
)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("task", "plan_with"),
    [*((t, "nominal") for t in TASK_NAMES), _BOX_MIDDLE, *((t, "middle") for t in TASK_NAMES[1:])],
)
def test_hard_variant_needs_force(task, plan_with):
    """Validation seeds: the feedback teacher >= 95 %, the same teacher blind <= 50 %, planned with the
    nominal task's hidden values or with the hard variant's expected ones."""
    seeds = list(range(900000, 900020))
    result = check_variant(task, "hard", seeds, jobs=2, progress=False, plan_with=plan_with)
    assert result["feedback_success_rate"] >= 0.95, result["feedback_success_rate"]
    assert result["blind_success_rate"] <= 0.5, result["blind_success_rate"]
