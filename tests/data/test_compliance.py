"""Adaptive stiffness, virtual target, the 3x3 stiffness matrix and wrench frame changes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irdp_data.compliance import StiffnessParams, adaptive_stiffness, stiffness_matrix, virtual_target
from irdp_data.errors import ConfigError
from irdp_data.frames import wrench_tcp_to_world, wrench_world_to_tcp


def test_adaptive_stiffness_follows_the_paper_piecewise_law():
    p = StiffnessParams()  # f_min 0.5, f_max 5, k_min 200, k_max 10000
    forces = np.array([[0, 0, 0], [0.3, 0, 0], [0.5, 0, 0], [0, 2.75, 0], [0, 0, -5.0], [3, 4, 12]], float)
    k = adaptive_stiffness(forces, p)
    slope = (10000 - 200) / (5 - 0.5)
    np.testing.assert_allclose(k[:3], 10000.0)  # below f_min and at it: k_max
    np.testing.assert_allclose(k[3], 10000 - slope * (2.75 - 0.5))  # the middle of the ramp
    np.testing.assert_allclose(k[4], 200.0)  # at f_max, sign does not matter
    np.testing.assert_allclose(k[5], 200.0)  # |f| = 13 > f_max: k_min
    assert np.all(np.diff(adaptive_stiffness(np.linspace(0, 8, 50)[:, None] * [[1, 0, 0]], p)) <= 0)


def test_adaptive_stiffness_uses_custom_parameters():
    p = StiffnessParams(f_min_n=1.0, f_max_n=3.0, k_min_n_per_m=100.0, k_max_n_per_m=500.0)
    np.testing.assert_allclose(adaptive_stiffness(np.array([[0, 2.0, 0]]), p), [300.0])


@pytest.mark.parametrize(
    "kwargs",
    [dict(f_min_n=5.0, f_max_n=5.0), dict(f_min_n=-1.0), dict(k_min_n_per_m=0.0), dict(k_min_n_per_m=2e4)],
)
def test_invalid_stiffness_parameters_say_what_was_expected(kwargs):
    with pytest.raises(ConfigError, match="expected"):
        StiffnessParams(**kwargs)


def test_virtual_target_lies_inside_the_pushed_surface():
    # A table pushes the tool up with +4 N (the stored sign: force on the TCP): the target is below the TCP.
    tcp = np.array([[0.4, 0.1, 0.02]])
    f = np.array([[0.0, 0.0, 4.0]])
    k = adaptive_stiffness(f)
    x_vt = virtual_target(tcp, f, k)
    np.testing.assert_allclose(x_vt, tcp - f / k[:, None])
    assert x_vt[0, 2] < tcp[0, 2]
    # No contact: the target is (almost) the TCP itself.
    np.testing.assert_allclose(virtual_target(tcp, np.zeros((1, 3)), np.array([1e4])), tcp)


def test_stiffness_matrix_has_k_adp_along_the_force_and_k_high_across():
    p = StiffnessParams(k_high_n_per_m=8000.0)
    f = np.array([[1.0, 2.0, -2.0], [0.0, 0.0, 0.0]])
    K = stiffness_matrix(f, p)
    k_adp = adaptive_stiffness(f, p)
    d = f[0] / np.linalg.norm(f[0])
    np.testing.assert_allclose(K[0] @ d, k_adp[0] * d, atol=1e-9)
    ortho = np.cross(d, [1.0, 0.0, 0.0])
    ortho /= np.linalg.norm(ortho)
    np.testing.assert_allclose(K[0] @ ortho, 8000.0 * ortho, atol=1e-9)
    np.testing.assert_allclose(K[0], K[0].T)
    np.testing.assert_allclose(K[1], k_adp[1] * np.eye(3))  # no force: isotropic k_adp
    # Inverting K along the force gives the same virtual-target offset as the scalar law.
    np.testing.assert_allclose(np.linalg.solve(K[0], f[0]), f[0] / k_adp[0])


def test_wrench_frames_round_trip_and_rotate_axes():
    rng = np.random.default_rng(0)
    q = Rotation.random(20, random_state=1).as_quat()
    w_world = rng.normal(size=(20, 6))
    w_tcp = wrench_world_to_tcp(w_world, q)
    np.testing.assert_allclose(wrench_tcp_to_world(w_tcp, q), w_world, atol=1e-12)
    # A tool pointing down (TCP z along world -z, a 180 deg turn about x): a world +z force reads -z in the TCP.
    down = Rotation.from_euler("x", np.pi).as_quat()[None]
    np.testing.assert_allclose(
        wrench_world_to_tcp(np.array([[0, 0, 4.0, 0, 0, 1.0]]), down), [[0, 0, -4.0, 0, 0, -1.0]], atol=1e-12
    )
    # Norms are frame independent.
    np.testing.assert_allclose(np.linalg.norm(w_tcp[:, :3], axis=1), np.linalg.norm(w_world[:, :3], axis=1))
