"""Robot-like latency in irdp-eval: the runner's asynchronous refresh (the current chunk continues
while the next computes) and compute time spent in simulated time in the real box_flip task, with
a command that arrives inside a control period switched to there."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from tiny_policies import random_rows, tiny_policy

from irdp_data.errors import ConfigError
from irdp_model.inference import InferenceConfig, make_runner
from irdp_model.policy import Policy
from pipelines.evaluate import EvalConfig, Latency, ObservationAdapter, evaluate, parse_latency, run_trial
from pipelines.evaluation.latency import CommandTimeline, refresh_delay
from pipelines.sim.env import MAX_SPEED_M_S, make_env


def test_refresh_delays_and_the_command_timeline() -> None:
    assert [refresh_delay(Latency(ms)) for ms in (0, 40, 50, 100, 200, 250)] == [
        (0, False),
        (1, True),
        (1, True),
        (1, False),
        (2, False),
        (3, True),
    ]
    tl = CommandTimeline("hold")
    tl.push((0, 0), 30.0, "a")  # ready 30 ms into period 0
    tl.push((1, 0), 100.0, "b")  # ready at period 1's start
    tl.push((1, 1), 160.0, "c")  # ready inside period 1, newer than b
    assert tl.period(0) == ("hold", -1, (0.03, "a"))
    assert tl.period(1) == ("b", 1, (pytest.approx(0.06), "c"))
    assert tl.period(2) == ("c", 1, None)  # the switched-to target stays commanded
    assert parse_latency("100,5") == Latency(100.0, 5.0) and parse_latency("measured") is None
    for bad in ("-1", "a", "1,2,3", "nan"):
        with pytest.raises(ConfigError, match="--latency-ms: expected SLOW"):
            parse_latency(bad)


@pytest.mark.parametrize("variant", ["implicitrdp", "rdp", "dp"])
def test_a_delayed_refresh_keeps_fast_stepping_the_current_chunk(variant: str) -> None:
    policy, rows = tiny_policy(variant), random_rows(13, seed=3)
    plain = make_runner(policy, InferenceConfig(seed=1))  # refreshes at 0, 6, 12
    long = make_runner(policy, InferenceConfig(seed=1, exec_horizon=9, incremental=False))  # chunk 0 up to step 8
    delayed = make_runner(policy, InferenceConfig(seed=1))
    delayed.set_refresh_delay(3, early=True)
    for r in (plain, long, delayed):
        r.reset()
    out = [(plain.act(row), long.act(row), delayed.act(row), delayed.early) for row in rows]
    assert [o[2] is None for o in out[:4]] == [True, True, True, False]  # the first chunk is ready at step 3
    # its fast step 2 is computed at step 2 (for a switch inside that period), then 3, 4, ...
    assert out[2][3].fast_step == 2 and out[2][3].chunk_row == policy.config.window.n_obs_steps - 1 + 2 + 1
    for k in range(3, 12):
        p, lg, d, _ = out[k]
        # steps 6-8: the refresh from step 6 computes while chunk 0 continues (fast steps 6-8, rows 8-10);
        # from step 9 chunk 6 at fast step 3, as the undelayed runner has it
        ref, i = (lg, k) if 6 <= k <= 8 else (p, k % 6 if k < 6 else k - 6)
        assert d.fast_step == i and d.chunk_row == ref.chunk_row and d.refreshed == (k == 6)
        np.testing.assert_allclose(d.pos_m, ref.pos_m, atol=1e-5)
    assert out[12][2].fast_step == 6 and out[12][2].refreshed  # the next refresh starts, chunk 6 continues
    assert [o[3] is not None for o in out].count(True) == 2 and out[8][3].fast_step == 2
    if variant == "implicitrdp":  # the attention record keeps one entry per control step
        recording = make_runner(policy, InferenceConfig(seed=1, record_attention=True))
        recording.set_refresh_delay(3, early=True)
        recording.reset()
        for row in rows:
            recording.act(row)
        visual = np.array([a.visual for a in recording.attention])
        assert len(visual) == 13 and np.isnan(visual[:3]).all() and np.isfinite(visual[3:]).all()
    assert delayed.max_refresh_delay() == 6  # min(h_e 6, horizon 16 - h_o 2 - h_e 6 - l 1 + 1)
    with pytest.raises(ConfigError, match=r"expected 0 to 6 control steps.*got 7"):
        delayed.set_refresh_delay(7)


def test_a_command_switched_inside_a_period_takes_over_from_the_pose_reached() -> None:
    envs = [make_env("box_flip", seed=3, image_size=(16, 16)) for _ in range(3)]
    try:
        obs = [e.reset(3) for e in envs][0]
        p0, q = obs.tcp_pos_m, obs.tcp_quat_xyzw
        target, other, far = p0 + [0.01, 0, 0], p0 + [0, 0.01, 0], p0 + [0, 0.1, 0]
        plain = envs[0].step(target, q)
        switched = envs[1].step(target, q, (0.05, other, q))
        limited = envs[2].step(target, q, (0.05, far, q))
    finally:
        for e in envs:
            e.close()
    # 25 of the 50 physics steps head for the first target, the rest from the pose reached to the next
    np.testing.assert_array_equal(switched.pose_pos_m[:25], plain.pose_pos_m[:25])
    np.testing.assert_allclose(switched.pose_pos_m[24], p0 + [0.005, 0, 0], atol=1e-12)
    np.testing.assert_allclose(switched.pose_pos_m[-1], other, atol=1e-12)
    np.testing.assert_allclose(switched.cmd_pos_m, other, atol=1e-12)
    # a far next target is shortened to the speed limit over the half period left
    step = np.linalg.norm(limited.pose_pos_m[-1] - limited.pose_pos_m[24])
    assert step == pytest.approx(MAX_SPEED_M_S * 0.05) and np.linalg.norm(plain.pose_pos_m[-1] - target) < 1e-12


def _trial(ckpt: Path, latency: Latency, seed: int = 500, runner=None):
    env = make_env("box_flip", seed=seed, image_size=(32, 32))
    env.task.max_duration_s = 1.4
    policy = Policy.load(ckpt)
    runner = runner or make_runner(policy, InferenceConfig())
    adapter = ObservationAdapter(policy.config.window.wrench_key, None, 90, 0.0)
    try:
        return run_trial(env, runner, adapter, seed, latency=latency)
    finally:
        env.close()


def test_no_latency_commands_the_runners_own_targets(tiny_checkpoint: Path) -> None:
    none = _trial(tiny_checkpoint, Latency())
    # the same loop by hand: act, then step the sim with the target, nothing in between
    env = make_env("box_flip", seed=500, image_size=(32, 32))
    env.task.max_duration_s = 1.4
    policy = Policy.load(tiny_checkpoint)
    runner, adapter = (
        make_runner(policy, InferenceConfig()),
        ObservationAdapter(policy.config.window.wrench_key, None, 90, 0.0),
    )
    obs, runner_targets = env.reset(500), []
    runner.reset(500)
    adapter.reset()
    while True:
        t = runner.act(adapter.row(obs, True))
        runner_targets.append(t.pos_m)
        res = env.step(t.pos_m, t.quat_xyzw)
        obs = res.obs
        if res.done:
            break
    env.close()
    assert np.array_equal(none.command_pos_m, np.array(runner_targets))
    assert none.command_source == list(range(none.steps)) and not any(none.switches)
    assert none.command_chunk[:7] == [(0, 2), (0, 3), (0, 4), (0, 5), (0, 6), (0, 7), (6, 2)]


def test_a_slow_loop_of_two_and_a_half_periods_continues_the_chunk_and_switches_at_its_ready_time(
    tiny_checkpoint: Path,
) -> None:
    tr = _trial(tiny_checkpoint, Latency(slow_ms=250.0))
    hold = (-1, -1)
    # chunk 0 (from step 0) is ready at 250 ms: held pose for periods 0-2, its fast step 2 (row 4) from
    # 50 ms into period 2; chunk 6 is ready at 850 ms: chunk 0 keeps going (rows 8-10) until then
    assert tr.command_chunk[:10] == [hold, hold, hold, (0, 5), (0, 6), (0, 7), (0, 8), (0, 9), (0, 10), (6, 5)]
    assert tr.switches[:10] == [None, None, (50.0, 0, 4), None, None, None, None, None, (50.0, 6, 4), None]
    assert tr.command_source[:4] == [-1, -1, -1, 3] and tr.summary()["switches"] == 2
    np.testing.assert_array_equal(tr.tcp_pos_m[:3], np.repeat(tr.tcp_pos_m[:1], 3, axis=0))  # held until then
    assert np.abs(tr.tcp_pos_m[3] - tr.tcp_pos_m[0]).max() > 1e-5
    again = _trial(tiny_checkpoint, Latency(slow_ms=250.0))  # deterministic for a given latency
    np.testing.assert_array_equal(again.tcp_pos_m, tr.tcp_pos_m)


def test_a_sub_period_latency_is_resolved_inside_the_period(tiny_checkpoint: Path) -> None:
    zero, half, whole = (_trial(tiny_checkpoint, Latency(slow_ms=ms)) for ms in (0.0, 50.0, 100.0))
    assert zero.command_chunk[0] == (0, 2) and zero.switches[0] is None
    assert half.command_chunk[0] == (-1, -1) and half.switches[0] == (50.0, 0, 2)  # chunk 0 from 50 ms on
    assert whole.command_chunk[0] == (-1, -1) and whole.switches[0] is None  # held for the whole period
    # the applied commands, and so the sim's TCP after the first period, differ all three ways
    ends = [t.tcp_pos_m[1] for t in (zero, half, whole)]
    assert min(np.abs(a - b).max() for a, b in ((ends[0], ends[1]), (ends[1], ends[2]), (ends[0], ends[2]))) > 1e-5
    fast = _trial(tiny_checkpoint, Latency(fast_ms=30.0))  # each fast step's target from 30 ms into its period
    assert fast.switches[1] == (30.0, 0, 3) and fast.command_chunk[1] == (0, 2) and fast.command_source[1] == 0


def test_a_slow_loop_the_chunk_cannot_cover_is_refused_in_one_line(tmp_path: Path, tiny_checkpoint: Path) -> None:
    cfg = EvalConfig(task="box_flip", trials=1, seed_base=500, camera_size=(32, 32), max_seconds=0.9, plots=False)
    with pytest.raises(ConfigError) as err:
        evaluate(tiny_checkpoint, EvalConfig(**{**cfg.__dict__, "latency_ms": "650"}), tmp_path / "big", progress=False)
    assert "at most 600 ms" in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "big").exists()
    s = evaluate(tiny_checkpoint, EvalConfig(**{**cfg.__dict__, "latency_ms": "600"}), tmp_path / "ok", progress=False)
    assert s["trials"][0]["first_command_step"] == 6 and s["trials"][0]["steps"] == 9  # chunk 0 from step 6


def test_eval_measures_this_machines_latency_and_reports_it(tmp_path: Path, tiny_checkpoint: Path) -> None:
    cfg = EvalConfig(
        task="box_flip",
        trials=1,
        seed_base=500,
        camera_size=(32, 32),
        max_seconds=0.6,
        plots=False,
        latency_ms="measured",
    )
    s = evaluate(tiny_checkpoint, cfg, tmp_path / "m", progress=False)
    lat = s["compute_latency_ms"]
    assert (
        lat["measured"] is True
        and lat["slow"] >= 0
        and lat["fast"] > 0
        and np.isfinite([lat["slow"], lat["fast"]]).all()
    )
    row = json.loads((tmp_path / "m" / "trials.jsonl").read_text())
    assert row["seed"] == 500 and row == s["trials"][0]


def test_a_served_runner_takes_a_fast_latency_only(tmp_path: Path, tiny_checkpoint: Path, serve) -> None:
    pytest.importorskip("zmq")
    server = serve()
    cfg = EvalConfig(task="box_flip", trials=1, seed_base=500, camera_size=(32, 32), max_seconds=0.3, plots=False)
    with pytest.raises(ConfigError, match=r"--latency-ms: a slow-loop latency needs the in-process runner"):
        evaluate(None, EvalConfig(**{**cfg.__dict__, "latency_ms": "100"}), tmp_path / "slow", server=server.endpoint)
    assert not (tmp_path / "slow").exists()
    s = evaluate(None, EvalConfig(**{**cfg.__dict__, "latency_ms": "0,30"}), tmp_path / "fast", server=server.endpoint)
    assert s["trials"][0]["switches"] == 3  # each of the 3 periods switches to its own target 30 ms in
