"""The RDP baseline's slow-fast loop (irdp_model/rdp_runner.py) on tiny random-weight policies."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from tiny_policies import random_rows, tiny_policy

from irdp_model.inference import InferenceConfig, chunk_wrench_rows, make_runner
from irdp_model.policies import RDPPolicy
from irdp_model.policy import Policy
from irdp_model.rdp_runner import RDPRunner


@pytest.mark.parametrize("latency", [0, 1, 2])
def test_streaming_decode_equals_one_shot_decode_with_the_same_force(latency: int) -> None:
    policy = tiny_policy("rdp")
    h_o, horizon = policy.config.window.n_obs_steps, policy.config.window.horizon
    runner = make_runner(policy, InferenceConfig(exec_horizon=6, latency_steps=latency, seed=3))
    assert isinstance(runner, RDPRunner)
    rng = np.random.default_rng(0)
    for i, row in enumerate(random_rows(6, seed=1)):
        target = runner.act(row)
        length = h_o + i + latency
        assert target.chunk_row == length - 1 == h_o - 1 + i + latency  # Alg. 1's row for latency l
        streamed = runner.fast_step(i)
        used = chunk_wrench_rows(runner.wrench, runner.chunk_start, h_o, length, runner.lag)
        future = rng.normal(0.0, 3.0, (horizon - length, 6))  # whatever comes later must not change the prefix
        full = policy.decode_latent(runner.latent, np.concatenate([used, future]))
        torch.testing.assert_close(streamed, full[:, :length], atol=0, rtol=0)
        np.testing.assert_allclose(
            target.pos_m, policy.decode(full[:, :length], runner.pos[0], runner.quat[0]).pos_m[-1], atol=1e-12
        )


def test_the_fast_loop_decodes_the_newest_force_and_the_slow_loop_runs_once_per_chunk() -> None:
    policy = tiny_policy("rdp")
    n_latent = []
    original = policy.sample_latent

    def counting(*args, **kwargs):
        n_latent.append(1)
        return original(*args, **kwargs)

    policy.sample_latent = counting  # type: ignore[method-assign]
    cfg = InferenceConfig(exec_horizon=4, latency_steps=1, seed=5)
    rows_a, rows_b = random_rows(6, seed=4), random_rows(6, seed=4)
    rows_b[2].wrench = rows_b[2].wrench + np.array([4.0, -3.0, 5.0, 0.1, 0.0, -0.1])
    out = []
    for rows in (rows_a, rows_b):
        runner = make_runner(policy, cfg)
        targets = [runner.act(r) for r in rows]
        assert [t.refreshed for t in targets] == [i % 4 == 0 for i in range(6)]
        out.append([t.pos_m for t in targets])
    assert len(n_latent) == 4  # two chunks per rollout: one latent each
    np.testing.assert_array_equal(out[0][1], out[1][1])  # same inputs so far: bit-identical
    assert np.abs(out[0][2] - out[1][2]).max() > 1e-7  # the step that saw the new force moved
    # receding mode (no fast loop): inside a chunk the force no longer changes what is executed
    rec_a, rec_b = (make_runner(policy, InferenceConfig(mode="receding", exec_horizon=4, seed=5)) for _ in range(2))
    a = [rec_a.act(r).pos_m for r in rows_a[:4]]
    b = [rec_b.act(r).pos_m for r in rows_b[:4]]
    np.testing.assert_array_equal(np.array(a), np.array(b))
    # the latent's noise is seeded: a reset replays the rollout
    runner = make_runner(policy, cfg)
    first = [runner.act(r).pos_m for r in rows_a]
    runner.reset()
    np.testing.assert_array_equal(np.array(first), np.array([runner.act(r).pos_m for r in rows_a]))


def test_rdp_checkpoint_round_trips(tmp_path) -> None:
    policy = tiny_policy("rdp", seed=2)
    policy.save(tmp_path)
    loaded = Policy.load(tmp_path)
    assert isinstance(loaded, RDPPolicy) and loaded.config.architecture == "rdp"
    sd, ld = policy.model.state_dict(), loaded.model.state_dict()
    assert sd.keys() == ld.keys() and any(k.startswith("at.") for k in sd) and any(k.startswith("ldp.") for k in sd)
    assert all(torch.equal(sd[k], ld[k]) for k in sd)
    np.testing.assert_array_equal(loaded.normalizer.stats["latent"][1], policy.normalizer.stats["latent"][1])
    rows = random_rows(4, seed=9)
    obs = {
        "images": np.stack([r.image for r in rows]),
        "tcp_pos": np.stack([r.tcp_pos_m for r in rows]),
        "tcp_quat": np.stack([r.tcp_quat_xyzw for r in rows]),
        "wrench": np.stack([r.wrench for r in rows]),
    }
    a = policy.predict_chunk(obs, torch.Generator().manual_seed(0))
    b = loaded.predict_chunk(obs, torch.Generator().manual_seed(0))
    assert a.pos_m.shape == (16, 3)
    np.testing.assert_array_equal(a.pos_m, b.pos_m)


def test_irdp_eval_runs_an_rdp_checkpoint_with_its_slow_fast_loop(tmp_path) -> None:
    from pipelines.evaluate import EvalConfig, evaluate

    tiny_policy("rdp").save(tmp_path)
    cfg = EvalConfig(task="box_flip", trials=1, seed_base=500, camera_size=(32, 32), max_seconds=0.5, plots=False)
    res = evaluate(tmp_path, cfg, tmp_path / "eval", progress=False)
    assert res["mode"] == "slow_fast" and res["method"] == "rdp" and res["trials"][0]["steps"] == 5
    res = evaluate(
        tmp_path, replace(cfg, inference=InferenceConfig(mode="receding")), tmp_path / "eval_rec", progress=False
    )
    assert res["mode"] == "receding"
