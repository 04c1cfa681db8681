import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irdp_model.actions import (
    point_to_absolute,
    point_to_relative,
    pose_from_vector,
    pose_vector,
    quat_to_rot,
    rot_to_quat,
    rotation_dim,
    to_absolute,
    to_relative,
)


def _poses(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)), Rotation.random(n, random_state=seed).as_quat()


def _angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    return (Rotation.from_quat(q1).inv() * Rotation.from_quat(q2)).magnitude()


@pytest.mark.parametrize("rep", ["euler", "6d"])
def test_relative_absolute_round_trip(rep: str) -> None:
    pos, quat = _poses(50, 1)
    ref_pos, ref_quat = pos[7], quat[7]
    rel = to_relative(pos, quat, ref_pos, ref_quat, rep)
    assert rel.shape == (50, 3 + rotation_dim(rep))
    back_pos, back_quat = to_absolute(rel, ref_pos, ref_quat, rep)
    np.testing.assert_allclose(back_pos, pos, atol=1e-12)
    assert _angle(back_quat, quat).max() < 1e-9
    # the reference itself is the identity: zero translation, zero (euler) or identity-columns (6d) rotation
    ident = np.zeros(3) if rep == "euler" else np.array([1, 0, 0, 0, 1, 0.0])
    np.testing.assert_allclose(rel[7], np.concatenate([np.zeros(3), ident]), atol=1e-12)


def test_relative_is_expressed_in_the_reference_frame() -> None:
    # reference yawed 90 degrees: a world +x step is a -y step in the reference TCP frame
    ref_quat = Rotation.from_euler("z", 90, degrees=True).as_quat()
    rel = to_relative(np.array([[1.0, 2.0, 3.0]]), ref_quat[None], np.array([0.0, 2.0, 3.0]), ref_quat, "euler")
    np.testing.assert_allclose(rel[0], [0.0, -1.0, 0.0, 0.0, 0.0, 0.0], atol=1e-12)
    pts = np.random.default_rng(0).normal(size=(5, 3))
    np.testing.assert_allclose(
        point_to_absolute(point_to_relative(pts, [1, 2, 3], ref_quat), [1, 2, 3], ref_quat), pts, atol=1e-12
    )


@pytest.mark.parametrize("rep", ["euler", "6d"])
def test_rotation_representation_round_trip(rep: str) -> None:
    _, quat = _poses(100, 2)
    x = quat_to_rot(quat, rep)
    assert x.shape == (100, rotation_dim(rep))
    assert _angle(rot_to_quat(x, rep), quat).max() < 1e-9
    pos, q = pose_from_vector(pose_vector(np.ones((100, 3)), quat, rep), rep)
    np.testing.assert_allclose(pos, 1.0)
    assert _angle(q, quat).max() < 1e-9


def test_6d_gram_schmidt_projects_noisy_input_to_a_rotation() -> None:
    _, quat = _poses(20, 3)
    x = quat_to_rot(quat, "6d") + np.random.default_rng(0).normal(scale=1e-3, size=(20, 6))
    m = Rotation.from_quat(rot_to_quat(x, "6d")).as_matrix()
    np.testing.assert_allclose(m @ np.swapaxes(m, 1, 2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    assert _angle(rot_to_quat(x, "6d"), quat).max() < 1e-2


def test_unknown_representation_is_refused() -> None:
    with pytest.raises(ValueError, match="expected 'euler' or '6d'"):
        rotation_dim("quat")  # type: ignore[arg-type]
