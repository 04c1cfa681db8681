"""Action representations: relative poses w.r.t. the last observed TCP pose, Euler / 6D rotations.

Pure numpy/scipy, no I/O. Quaternions are x, y, z, w (scipy order), "world from TCP".

A pose vector is [x, y, z, r...] with r the rotation in the chosen representation:
- "euler": extrinsic x-y-z angles [rad] (scipy "xyz"); three independent numbers, which the paper
  found more stable to regress than 6D (Sec. III-D). Relative rotations stay small, so the Euler
  discontinuities and gimbal lock are never reached.
- "6d": the first two columns of the rotation matrix (Zhou et al. 2019), mapped back by
  Gram-Schmidt; continuous but coupled.

Relative poses are expressed in the reference TCP frame (UMI convention):
    p_rel = R_ref^T (p - p_ref),    R_rel = R_ref^T R
so that the same motion relative to the gripper gives the same action wherever the robot is.
Points (virtual targets) use the same map as positions, which keeps x_vt and the action in one
Cartesian space, as VRR requires.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "RotationRep",
    "rotation_dim",
    "quat_to_rot",
    "rot_to_quat",
    "pose_vector",
    "pose_from_vector",
    "to_relative",
    "to_absolute",
    "point_to_relative",
    "point_to_absolute",
]

RotationRep = Literal["euler", "6d"]
_EULER_SEQ = "xyz"


def rotation_dim(rep: RotationRep) -> int:
    """Number of numbers a rotation takes in `rep`."""
    if rep == "euler":
        return 3
    if rep == "6d":
        return 6
    raise ValueError(f"rotation: expected 'euler' or '6d', got {rep!r}")


def _rot_to_rep(rot: Rotation, rep: RotationRep) -> np.ndarray:
    if rep == "euler":
        return rot.as_euler(_EULER_SEQ)
    if rep == "6d":
        m = rot.as_matrix()  # (..., 3, 3); columns are the TCP axes in world coordinates
        return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)
    raise ValueError(f"rotation: expected 'euler' or '6d', got {rep!r}")


def _rep_to_rot(x: np.ndarray, rep: RotationRep) -> Rotation:
    x = np.asarray(x, dtype=np.float64)
    if rep == "euler":
        return Rotation.from_euler(_EULER_SEQ, x)
    if rep == "6d":
        a, b = x[..., :3], x[..., 3:6]
        e1 = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
        b = b - np.sum(e1 * b, axis=-1, keepdims=True) * e1
        e2 = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
        e3 = np.cross(e1, e2)
        return Rotation.from_matrix(np.stack([e1, e2, e3], axis=-1))
    raise ValueError(f"rotation: expected 'euler' or '6d', got {rep!r}")


def quat_to_rot(quat_xyzw: np.ndarray, rep: RotationRep) -> np.ndarray:
    """(..., 4) quaternions -> (..., rotation_dim(rep))."""
    return _rot_to_rep(Rotation.from_quat(np.asarray(quat_xyzw, dtype=np.float64)), rep)


def rot_to_quat(x: np.ndarray, rep: RotationRep) -> np.ndarray:
    """(..., rotation_dim(rep)) -> (..., 4) quaternions x, y, z, w."""
    return _rep_to_rot(x, rep).as_quat()


def pose_vector(pos_m: np.ndarray, quat_xyzw: np.ndarray, rep: RotationRep = "euler") -> np.ndarray:
    """Absolute pose vector (n, 3 + R) from positions (n, 3) and quaternions (n, 4)."""
    return np.concatenate([np.asarray(pos_m, dtype=np.float64), quat_to_rot(quat_xyzw, rep)], axis=-1)


def pose_from_vector(vec: np.ndarray, rep: RotationRep = "euler") -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `pose_vector`: (positions (n, 3), quaternions (n, 4))."""
    vec = np.asarray(vec, dtype=np.float64)
    return vec[..., :3].copy(), rot_to_quat(vec[..., 3:], rep)


def point_to_relative(points_m: np.ndarray, ref_pos_m: np.ndarray, ref_quat_xyzw: np.ndarray) -> np.ndarray:
    """World points (n, 3) -> coordinates in the reference TCP frame."""
    ref_inv = Rotation.from_quat(np.asarray(ref_quat_xyzw, dtype=np.float64)).inv()
    return ref_inv.apply(np.asarray(points_m, dtype=np.float64) - np.asarray(ref_pos_m, dtype=np.float64))


def point_to_absolute(points_rel_m: np.ndarray, ref_pos_m: np.ndarray, ref_quat_xyzw: np.ndarray) -> np.ndarray:
    """Inverse of `point_to_relative`."""
    ref = Rotation.from_quat(np.asarray(ref_quat_xyzw, dtype=np.float64))
    return ref.apply(np.asarray(points_rel_m, dtype=np.float64)) + np.asarray(ref_pos_m, dtype=np.float64)


def to_relative(
    pos_m: np.ndarray,
    quat_xyzw: np.ndarray,
    ref_pos_m: np.ndarray,
    ref_quat_xyzw: np.ndarray,
    rep: RotationRep = "euler",
) -> np.ndarray:
    """Poses (n, 3) + (n, 4) -> pose vectors (n, 3 + R) relative to one reference pose (3,) + (4,)."""
    ref_inv = Rotation.from_quat(np.asarray(ref_quat_xyzw, dtype=np.float64)).inv()
    rel_rot = ref_inv * Rotation.from_quat(np.asarray(quat_xyzw, dtype=np.float64))
    rel_pos = point_to_relative(pos_m, ref_pos_m, ref_quat_xyzw)
    return np.concatenate([rel_pos, _rot_to_rep(rel_rot, rep)], axis=-1)


def to_absolute(
    rel_vec: np.ndarray,
    ref_pos_m: np.ndarray,
    ref_quat_xyzw: np.ndarray,
    rep: RotationRep = "euler",
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `to_relative`: relative pose vectors (n, 3 + R) -> world (positions, quaternions)."""
    rel_vec = np.asarray(rel_vec, dtype=np.float64)
    ref_rot = Rotation.from_quat(np.asarray(ref_quat_xyzw, dtype=np.float64))
    pos = point_to_absolute(rel_vec[..., :3], ref_pos_m, ref_quat_xyzw)
    quat = (ref_rot * _rep_to_rot(rel_vec[..., 3:], rep)).as_quat()
    return pos, quat
