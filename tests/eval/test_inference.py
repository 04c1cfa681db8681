"""Consistent inference (paper Alg. 1) and receding-horizon execution on tiny random-weight policies."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tiny_policies import random_rows, tiny_policy

from irdp_data.errors import ConfigError
from irdp_model.inference import (
    ConsistentRunner,
    InferenceConfig,
    RecedingHorizonRunner,
    chunk_wrench_rows,
    make_runner,
)
from irdp_model.model import sinusoidal_embedding


def _one_shot(policy, runner, wrench_rows: np.ndarray) -> torch.Tensor:
    """Full-horizon DDIM of the runner's current chunk (same slow context, same A^K) with `wrench_rows`."""
    fast = policy.encode_fast(wrench_rows)
    return policy.sample(runner.slow, fast, runner.noise)


@pytest.mark.parametrize("latency", [0, 1, 2])
def test_streaming_prefix_equals_one_shot_denoise(latency: int) -> None:
    policy = tiny_policy("implicitrdp")
    h_o, horizon = policy.config.window.n_obs_steps, policy.config.window.horizon
    runner = ConsistentRunner(policy, InferenceConfig(exec_horizon=6, latency_steps=latency, seed=3))
    rng = np.random.default_rng(0)
    for i, row in enumerate(random_rows(6, seed=1)):
        target = runner.act(row)
        length = h_o + i + latency
        assert target.chunk_row == length - 1 == h_o - 1 + i + latency
        streamed = runner.fast_step(i)[1]
        used = chunk_wrench_rows(runner.wrench, runner.chunk_start, h_o, length, runner.lag)
        # Any future rows: the causal model must not let them change the prefix.
        future = rng.normal(0.0, 3.0, (horizon - length, 6))
        full = _one_shot(policy, runner, np.concatenate([used, future]))
        torch.testing.assert_close(streamed, full[:, :length], atol=1e-5, rtol=0)
        decoded = policy.decode(full[:, :length], runner.pos[0], runner.quat[0])
        np.testing.assert_allclose(target.pos_m, decoded.pos_m[-1], atol=1e-6)


def test_with_zero_latency_every_executed_action_matches_the_chunk_denoised_at_its_end() -> None:
    policy = tiny_policy("implicitrdp")
    h_o = policy.config.window.n_obs_steps
    runner = ConsistentRunner(policy, InferenceConfig(exec_horizon=5, latency_steps=0, seed=5))
    targets = [runner.act(r) for r in random_rows(5, seed=2)]
    observed = chunk_wrench_rows(
        runner.wrench, 0, h_o, h_o + 4, runner.lag
    )  # every row of the chunk was observed by now
    full = _one_shot(
        policy, runner, np.concatenate([observed, np.zeros((policy.config.window.horizon - len(observed), 6))])
    )
    chunk = policy.decode(full, runner.pos[0], runner.quat[0])
    for i, t in enumerate(targets):
        np.testing.assert_allclose(t.pos_m, chunk.pos_m[h_o - 1 + i], atol=1e-6)


def test_the_fast_loop_reacts_to_the_wrench_inside_a_chunk() -> None:
    """Sanity for the equality tests above: the force really enters the executed action."""
    policy = tiny_policy("implicitrdp")
    rows_a = random_rows(3, seed=4)
    rows_b = random_rows(3, seed=4)
    rows_b[2].wrench = rows_b[2].wrench + np.array([4.0, -3.0, 5.0, 0.1, 0.0, -0.1])
    out = []
    for rows in (rows_a, rows_b):
        runner = ConsistentRunner(policy, InferenceConfig(exec_horizon=6, seed=0))
        out.append([runner.act(r).pos_m for r in rows])
    np.testing.assert_array_equal(out[0][1], out[1][1])  # same inputs so far: bit-identical
    assert np.abs(out[0][2] - out[1][2]).max() > 1e-7


def test_slow_loop_refreshes_every_exec_horizon_and_noise_is_seeded() -> None:
    policy = tiny_policy("implicitrdp")
    calls = []
    original = policy.encode_slow

    def counting(*args, **kwargs):
        calls.append(len(calls))
        return original(*args, **kwargs)

    policy.encode_slow = counting  # type: ignore[method-assign]
    runner = ConsistentRunner(policy, InferenceConfig(exec_horizon=4, latency_steps=1, seed=11))
    rows = random_rows(10, seed=6)
    targets = [runner.act(r) for r in rows]
    assert [t.refreshed for t in targets] == [i % 4 == 0 for i in range(10)]
    assert [t.fast_step for t in targets] == [i % 4 for i in range(10)]
    assert len(calls) == 3  # steps 0, 4, 8: slow observations encoded once per chunk
    # a chunk starts at the newest slow observation: the last chunk (steps 8, 9) at the pose of step 8
    np.testing.assert_allclose(runner.pos[runner.chunk_start], rows[8].tcp_pos_m)
    # each chunk draws new noise from the seeded generator; a reset with the same seed replays it bit for bit
    first = [t.pos_m for t in targets]
    runner.reset()
    again = [runner.act(r).pos_m for r in rows]
    np.testing.assert_array_equal(np.array(first), np.array(again))
    runner.reset(seed=12)
    other = [runner.act(r).pos_m for r in rows]
    assert not np.allclose(np.array(first), np.array(other))


@pytest.mark.parametrize("variant", ["no_ssl", "dp"])
def test_open_loop_models_execute_one_chunk_per_refresh(variant: str) -> None:
    policy = tiny_policy(variant)
    cfg = InferenceConfig(exec_horizon=6, latency_steps=1, seed=2)
    runner = make_runner(policy, cfg)
    assert isinstance(runner, RecedingHorizonRunner)
    n_denoise = []
    original = policy.model.denoise

    def counting(*args, **kwargs):
        n_denoise.append(1)
        return original(*args, **kwargs)

    policy.model.denoise = counting  # type: ignore[method-assign]
    rows = random_rows(8, seed=7)
    targets = [runner.act(r) for r in rows]
    steps = policy.config.diffusion.inference_steps
    assert len(n_denoise) == 2 * steps  # chunks at steps 0 and 6 only
    h_o = policy.config.window.n_obs_steps
    for i, t in enumerate(targets[:6]):
        assert t.chunk is targets[0].chunk and t.chunk_row == h_o + i  # receding horizon: rows h_o-1+l+i
        np.testing.assert_array_equal(t.pos_m, targets[0].chunk.pos_m[h_o + i])
    assert targets[6].refreshed and targets[6].chunk is not targets[0].chunk
    # open loop: a wrench change inside the chunk does not change what is executed before the refresh
    rows_b = random_rows(8, seed=7)
    for r in rows_b[1:6]:
        r.wrench = r.wrench + 5.0
    runner_b = make_runner(policy, cfg)
    for a, r in zip(targets[:6], rows_b[:6]):
        np.testing.assert_array_equal(a.pos_m, runner_b.act(r).pos_m)


def test_ssl_model_in_receding_mode_and_config_checks() -> None:
    policy = tiny_policy("implicitrdp")
    assert isinstance(make_runner(policy, InferenceConfig(mode="receding")), RecedingHorizonRunner)
    assert isinstance(make_runner(policy), ConsistentRunner)
    with pytest.raises(ConfigError, match="closed_loop needs a model with SSL"):
        make_runner(tiny_policy("no_ssl"), InferenceConfig(mode="closed_loop"))
    with pytest.raises(ConfigError, match="h_o \\+ h_e \\+ l - 1 <= horizon 16"):
        make_runner(policy, InferenceConfig(exec_horizon=15, latency_steps=1))
    with pytest.raises(ConfigError, match="exec_horizon: expected >= 1, got 0"):
        InferenceConfig(exec_horizon=0)


def test_attention_shares_are_recorded_per_step_and_sum_to_one() -> None:
    policy = tiny_policy("implicitrdp")
    runner = ConsistentRunner(policy, InferenceConfig(exec_horizon=3, record_attention=True))
    plain = ConsistentRunner(policy, InferenceConfig(exec_horizon=3))
    rows = random_rows(4, seed=8)
    for r in rows:
        a, b = runner.act(r), plain.act(r)
        np.testing.assert_allclose(a.pos_m, b.pos_m, atol=1e-5)  # recording does not change the action
    assert len(runner.attention) == 4
    for share in runner.attention:
        assert share.visual > 0 and share.force > 0
        assert abs(share.visual + share.force + share.other - 1.0) < 1e-5


@pytest.mark.parametrize(("latency", "lag"), [(1, 1), (1, 0), (2, 1)])
def test_incremental_path_runs_only_new_rows_and_matches_the_full_prefix_path(latency: int, lag: int) -> None:
    policy = tiny_policy("implicitrdp", fast_lag_steps=lag)
    rows_seen: list[int] = []
    handle = policy.model.denoiser.register_forward_pre_hook(lambda m, args: rows_seen.append(args[0].shape[1]))
    fast = ConsistentRunner(policy, InferenceConfig(exec_horizon=6, latency_steps=latency, seed=9))
    full = ConsistentRunner(policy, InferenceConfig(exec_horizon=6, latency_steps=latency, seed=9, incremental=False))
    steps = policy.config.diffusion.inference_steps
    h_o = policy.config.window.n_obs_steps
    for n, row in enumerate(random_rows(9, seed=10)):
        rows_seen.clear()
        a = fast.act(row)
        i = n % 6
        # chunk start: the h_o + l rows of the first prefix; then the new row and the l - lag held
        # rows whose wrench got observed (none when the lag covers the latency)
        expected = h_o + latency if i == 0 else 1 + max(0, latency - lag)
        assert fast.chunk_cache.last_rows == expected, (n, fast.chunk_cache.last_rows)
        assert rows_seen == [expected] * steps  # the same denoiser module, on the changed rows only
        rows_seen.clear()
        b = full.act(row)
        assert rows_seen == [h_o + i + latency] * steps  # the full path denoises the whole prefix every step
        np.testing.assert_allclose(a.pos_m, b.pos_m, atol=1e-6)
        np.testing.assert_allclose(a.chunk.raw, b.chunk.raw, rtol=1e-5, atol=1e-5)  # k_adp is ~1e4 N/m
    handle.remove()


def test_chunk_cache_memory_keys_values_match_the_modules_at_every_ddim_step() -> None:
    """The cross-attention memory is filled once per chunk (time, slow) and once per fast step for
    all DDIM steps (fast tokens): it must equal [time_k, slow, fast] as the one-shot call builds it."""
    policy = tiny_policy("implicitrdp")
    den = policy.model.denoiser
    runner = ConsistentRunner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=4))
    for row in random_rows(4, seed=11):
        runner.act(row)
    state = runner.chunk_cache
    cache, n = state.cache, state.fast.shape[1]
    assert cache.fast_rows == n
    with torch.no_grad():
        extra_fast = den.mem_norm(state.fast + den.fast_pos[:, :n])
        for s, k in enumerate(policy.schedule.timesteps()):
            t = den.mem_norm(den.time_mlp(sinusoidal_embedding(torch.tensor([k]), den.time_dim))[:, None])
            for blk, kv_slow, mem in zip(den.blocks, runner.slow.kv, cache.memory):
                expected = torch.cat(
                    [blk.cross_attn.keys_values(t), kv_slow, blk.cross_attn.keys_values(extra_fast)], dim=3
                )
                torch.testing.assert_close(mem[:, s, :, :, : cache.n_mem + n], expected, atol=1e-6, rtol=0)


def test_incremental_fast_tokens_continue_the_gru_and_match_the_one_shot_encoding() -> None:
    """The cached fast step runs the GRU only on the changed wrench rows, from the cached hidden
    state: settled tokens are reused bit for bit, new ones equal the padded one-shot encoding."""
    policy = tiny_policy("implicitrdp")
    h_o = policy.config.window.n_obs_steps
    runner = ConsistentRunner(policy, InferenceConfig(exec_horizon=6, latency_steps=2, seed=1))
    previous = None
    for i, row in enumerate(random_rows(6, seed=12)):
        runner.act(row)
        cache = runner.chunk_cache
        length = h_o + i + 2
        lag = policy.config.window.fast_lag_steps
        assert cache.gru_rows == (
            policy.config.window.horizon if i == 0 else 3 - lag
        )  # padded first call, then l - lag + 1 rows
        fast = cache.fast
        assert fast.shape[1] == length
        expected = policy.encode_fast(chunk_wrench_rows(runner.wrench, runner.chunk_start, h_o, length, runner.lag))
        torch.testing.assert_close(fast, expected, atol=1e-6, rtol=0)
        if previous is not None:  # the rows observed before this step: reused, not recomputed
            torch.testing.assert_close(fast[:, : length - 3 + lag], previous[:, : length - 3 + lag], atol=0, rtol=0)
        previous = fast


def test_with_latency_equal_to_the_lag_every_wrench_row_was_observed() -> None:
    policy = tiny_policy("implicitrdp")  # default window.fast_lag_steps = 1
    h_o = policy.config.window.n_obs_steps
    runner = ConsistentRunner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=4))
    for i, row in enumerate(random_rows(6, seed=20)):
        runner.act(row)
        rows = chunk_wrench_rows(runner.wrench, runner.chunk_start, h_o, h_o + i + 1, runner.lag)
        # row j is the reading of step t - h_o + j: the last one is the newest reading, nothing held
        np.testing.assert_array_equal(rows[-1], runner.wrench[-1])
        if i >= 1:
            assert not np.array_equal(rows[-1], rows[-2])


def test_checkpoint_from_before_the_lag_setting_loads_with_its_old_alignment(tiny_checkpoint) -> None:
    import json

    from irdp_model.policy import Policy

    assert Policy.load(tiny_checkpoint).config.window.fast_lag_steps == 1
    meta_path = tiny_checkpoint / "config.json"
    meta = json.loads(meta_path.read_text())
    del meta["config"]["window"]["fast_lag_steps"]
    meta_path.write_text(json.dumps(meta))
    assert Policy.load(tiny_checkpoint).config.window.fast_lag_steps == 0
