"""Robot-like latency in irdp-eval: compute time spent in simulated time, in the real box_flip task."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from irdp_data.errors import ConfigError
from irdp_model.inference import InferenceConfig, make_runner
from irdp_model.policy import Policy
from pipelines.evaluate import EvalConfig, Latency, ObservationAdapter, evaluate, parse_latency, run_trial
from pipelines.evaluation.latency import CommandQueue, ready_step
from pipelines.sim.env import make_env


def test_ready_steps_and_the_newest_ready_command() -> None:
    slow = Latency(slow_ms=200.0)
    assert [ready_step(s, 0, slow) for s in range(4)] == [2, 2, 2, 3]  # nothing of a chunk before it exists
    assert [ready_step(s, 0, Latency(40.0, 0.0)) for s in range(3)] == [0, 1, 2]  # under half a period: in time
    assert [ready_step(s, 6, Latency(0.0, 100.0)) for s in (6, 7)] == [7, 8]
    assert ready_step(6, 6, Latency(120.0, 30.0)) == 8  # slow then fast: 150 ms, rounded half up
    q = CommandQueue("hold")
    q.push(0, 2, "a")
    q.push(1, 2, "b")
    assert q.command(0) == ("hold", -1) and q.command(1) == ("hold", -1)
    assert q.command(2) == ("b", 1) and q.command(3) == ("b", 1)  # the newest ready target, then held
    assert parse_latency("100,5") == Latency(100.0, 5.0) and parse_latency("measured") is None
    for bad in ("-1", "a", "1,2,3", "nan"):
        with pytest.raises(ConfigError, match="--latency-ms: expected SLOW"):
            parse_latency(bad)


def _trial(ckpt: Path, latency: Latency, seed: int = 500):
    env = make_env("box_flip", seed=seed, image_size=(32, 32))
    env.task.max_duration_s = 1.4
    policy = Policy.load(ckpt)
    runner = make_runner(policy, InferenceConfig())
    adapter = ObservationAdapter(policy.config.window.wrench_key, None, 90, 0.0)
    try:
        return run_trial(env, runner, adapter, seed, latency=latency)
    finally:
        env.close()


def test_latency_delays_the_first_chunk_by_exactly_its_compute_time(tiny_checkpoint: Path) -> None:
    none = _trial(tiny_checkpoint, Latency())
    assert none.command_source == list(range(none.steps))
    # a compute time under half a period goes through the queue and commands the same targets
    short = _trial(tiny_checkpoint, Latency(30.0, 10.0))
    np.testing.assert_array_equal(short.tcp_pos_m, none.tcp_pos_m)
    late = _trial(tiny_checkpoint, Latency(slow_ms=200.0))
    # h_e = 6: each chunk is commanded 2 steps after its observation, the last target held meanwhile
    assert late.command_source[:14] == [-1, -1, 2, 3, 4, 5, 5, 5, 8, 9, 10, 11, 11, 11]
    assert late.summary()["first_command_step"] == 2 and late.summary()["stale_steps"] == 6
    # the TCP stays at its initial pose for those 0.2 s, then moves; without latency it moves at once
    np.testing.assert_array_equal(late.tcp_pos_m[:3], np.repeat(none.tcp_pos_m[:1], 3, axis=0))
    assert np.abs(none.tcp_pos_m[1] - none.tcp_pos_m[0]).max() > 1e-4
    assert np.abs(late.tcp_pos_m[3] - late.tcp_pos_m[0]).max() > 1e-4
    again = _trial(tiny_checkpoint, Latency(slow_ms=200.0))  # deterministic for a given latency
    np.testing.assert_array_equal(again.tcp_pos_m, late.tcp_pos_m)
    fast = _trial(tiny_checkpoint, Latency(fast_ms=100.0))
    assert fast.command_source[:4] == [-1, 0, 1, 2]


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
