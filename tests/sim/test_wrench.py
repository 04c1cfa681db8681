"""Wrench sign and frame: pressing on the table gives +z in the world, rotated right into the TCP frame."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irdp_data.frames import wrench_tcp_to_world
from pipelines.sim.env import make_env
from pipelines.sim.scene import FINGER_LATERAL_STIFFNESS_N_PER_M, FINGER_STIFFNESS_N_PER_M, TIP_RADIUS_M
from pipelines.sim.tasks.base import tool_quat


def _press(env, quat, depth_m):
    """Hold the tool over free table, `depth_m` below first contact, until it settles."""
    env.reset(0)
    # The tip sphere's lowest point along -z, for this orientation, is the TCP point minus the radius.
    above = np.array([0.15, 0.1, TIP_RADIUS_M + 0.03])
    for _ in range(4):
        env.step(above, quat)
    target = above - np.array([0.0, 0.0, 0.03 + depth_m])
    for _ in range(8):
        res = env.step(target, quat)
    return res


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0])
def test_pressing_down_on_the_table(tilt_deg):
    env = make_env("hole_insert", seed=0, image_size=(32, 32))
    rot = Rotation.from_euler("x", np.deg2rad(tilt_deg)) * Rotation.from_quat(tool_quat())
    res = _press(env, rot.as_quat(), depth_m=0.008)
    obs = res.obs
    assert Rotation.from_quat(obs.tcp_quat_xyzw).approx_equal(rot, atol=1e-9)
    # The table pushes the fingertip up: +z in the world; sideways only what friction can hold.
    f_true = env.true_wrench_world()[:3]
    assert f_true[2] > 2.0
    assert np.linalg.norm(f_true[:2]) <= 0.75 * f_true[2]
    # The sensor reports it in the TCP frame (z along the tool, pointing down): rotated by the known tilt.
    f_tcp = obs.wrench_tcp[-10:, :3].mean(axis=0)
    np.testing.assert_allclose(f_tcp, rot.inv().apply(f_true), atol=0.3)  # bias + noise
    assert f_tcp[2] < -0.5 * f_true[2]
    # And the toolkit's own conversion brings it back to world +z.
    f_world = wrench_tcp_to_world(obs.wrench_tcp, obs.tcp_quat_xyzw)[-10:, :3].mean(axis=0)
    np.testing.assert_allclose(f_world, f_true, atol=0.3)


def test_contact_wrench_matches_the_fingertip_spring():
    """At rest the contact force on the fingertip equals its spring force (independent of the contact code)."""
    env = make_env("hole_insert", seed=0, image_size=(32, 32))
    res = _press(env, tool_quat(), depth_m=0.01)
    for _ in range(5):
        res = env.step(res.cmd_pos_m, res.cmd_quat_xyzw)
    world = env.true_wrench_world()
    rot = Rotation.from_quat(res.obs.tcp_quat_xyzw)
    q = env.data.qpos[[env.model.jnt_qposadr[env.model.joint(f"finger_{a}").id] for a in "xyz"]]
    k = np.array([FINGER_LATERAL_STIFFNESS_N_PER_M] * 2 + [FINGER_STIFFNESS_N_PER_M])
    spring_tcp = -k * q  # the spring pulls the fingertip back to rest
    np.testing.assert_allclose(rot.inv().apply(world[:3]), -spring_tcp, rtol=0.05, atol=0.05)
    assert world[2] > 4.0
