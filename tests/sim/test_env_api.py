"""The environment API the evaluation drives: shapes, rates, target limits, camera consistency."""

import numpy as np
import pytest

from pipelines.sim.env import MAX_SPEED_M_S, make_env


def test_observation_and_step_shapes():
    env = make_env("hole_insert", seed=1, image_size=(64, 48))
    obs = env.reset(1)
    assert obs.rgb.shape == (48, 64, 3) and obs.rgb.dtype == np.uint8
    assert obs.wrench_tcp.shape == (1, 6) and obs.wrench_t_ns.dtype == np.int64
    res = env.step(obs.tcp_pos_m, obs.tcp_quat_xyzw)
    assert res.obs.t_ns == 100_000_000
    assert res.obs.wrench_tcp.shape == (50, 6)
    np.testing.assert_array_equal(res.obs.wrench_t_ns, np.arange(1, 51) * 2_000_000)
    assert res.pose_pos_m.shape == (50, 3) and res.pose_quat_xyzw.shape == (50, 4)
    assert len(res.frames) == 1 and res.frames[-1][0] == res.obs.t_ns  # 10 Hz camera: one frame at the period end
    assert not res.done and res.reason == ""


def test_far_target_is_shortened_to_the_speed_limit():
    env = make_env("hole_insert", seed=2, image_size=(32, 32))
    obs = env.reset(2)
    res = env.step(obs.tcp_pos_m + np.array([0.2, 0.0, 0.0]), obs.tcp_quat_xyzw)
    moved = np.linalg.norm(res.obs.tcp_pos_m - obs.tcp_pos_m)
    assert abs(moved - MAX_SPEED_M_S * 0.1) < 1e-9


def test_bad_targets_are_refused():
    env = make_env("hole_insert", seed=2, image_size=(32, 32))
    obs = env.reset(2)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0, 0.1]), obs.tcp_quat_xyzw)
    with pytest.raises(ValueError, match="non-zero quaternion"):
        env.step(obs.tcp_pos_m, np.zeros(4))
    res = env.step(obs.tcp_pos_m, obs.tcp_quat_xyzw)  # the episode goes on
    assert res.obs.t_ns == 100_000_000


def test_policy_frames_equal_recording_frames_at_control_instants():
    a = make_env("switch_toggle", seed=3, image_size=(48, 48), camera_rate_hz=10)
    b = make_env("switch_toggle", seed=3, image_size=(48, 48), camera_rate_hz=30)
    obs_a, obs_b = a.reset(3), b.reset(3)
    for k in range(3):
        target = obs_a.tcp_pos_m + np.array([0.01, 0.0, -0.02]) * (k + 1)
        ra, rb = a.step(target, obs_a.tcp_quat_xyzw), b.step(target, obs_b.tcp_quat_xyzw)
        assert len(rb.frames) == 3 and len(ra.frames) == 1
        np.testing.assert_array_equal(ra.obs.rgb, rb.obs.rgb)
        np.testing.assert_array_equal(ra.obs.wrench_tcp, rb.obs.wrench_tcp)
        assert not np.array_equal(rb.frames[0][1], rb.frames[-1][1])  # the camera sees the motion
