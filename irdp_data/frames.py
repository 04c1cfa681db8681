"""Frame changes for wrenches and poses. Pure numpy (scipy only for composing poses), no I/O.

Quaternions are x, y, z, w (scipy order) and mean "world from TCP". The wrench rotation is
written out in numpy because importing scipy.spatial costs ~0.3 s, a sixth of a 1-minute ingest;
it is scipy's own arithmetic (tests/data/test_ingest_fast.py holds it equal to scipy bit for bit).
"""

from __future__ import annotations

import numpy as np

__all__ = ["wrench_tcp_to_world", "wrench_world_to_tcp", "compose_poses", "invert_pose", "rotation_matrices"]


def rotation_matrices(quat_xyzw: np.ndarray, inverse: bool = False) -> np.ndarray:
    """(N, 4) quaternions, or one (4,), normalised here -> (N, 3, 3) rotation matrices (their
    inverses with `inverse`)."""
    q = np.atleast_2d(np.asarray(quat_xyzw, dtype=np.float64))
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    if inverse:  # the conjugate
        x, y, z = -x, -y, -z
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    m = np.empty((len(q), 3, 3))
    m[:, 0, 0] = x2 - y2 - z2 + w2
    m[:, 1, 0] = 2 * (x * y + z * w)
    m[:, 2, 0] = 2 * (x * z - y * w)
    m[:, 0, 1] = 2 * (x * y - z * w)
    m[:, 1, 1] = -x2 + y2 - z2 + w2
    m[:, 2, 1] = 2 * (y * z + x * w)
    m[:, 0, 2] = 2 * (x * z + y * w)
    m[:, 1, 2] = 2 * (y * z - x * w)
    m[:, 2, 2] = -x2 - y2 + z2 + w2
    return m


def _rotate_wrench(wrench: np.ndarray, quat_xyzw: np.ndarray, inverse: bool) -> np.ndarray:
    v = np.asarray(wrench, dtype=np.float64)
    m = np.broadcast_to(rotation_matrices(quat_xyzw, inverse), (len(v), 3, 3))  # one pose for all rows, or one each
    return np.concatenate([np.einsum("ijk,ik->ij", m, v[:, :3]), np.einsum("ijk,ik->ij", m, v[:, 3:])], axis=1)


def wrench_tcp_to_world(wrench_tcp: np.ndarray, quat_world_tcp_xyzw: np.ndarray) -> np.ndarray:
    """Rotate (N, 6) [F, T] from the TCP frame into world axes with the TCP orientation at the same
    instant ((N, 4), or one (4,) for every row).

    Only the axes change: the torque stays about the TCP point (no lever-arm term), which is what
    the virtual target and the policy use.
    """
    return _rotate_wrench(wrench_tcp, quat_world_tcp_xyzw, inverse=False)


def wrench_world_to_tcp(wrench_world: np.ndarray, quat_world_tcp_xyzw: np.ndarray) -> np.ndarray:
    """Inverse of `wrench_tcp_to_world` (what a wrist sensor reports for a known world wrench)."""
    return _rotate_wrench(wrench_world, quat_world_tcp_xyzw, inverse=True)


def compose_poses(
    pos_ab_m: np.ndarray, quat_ab_xyzw: np.ndarray, pos_bc_m: np.ndarray, quat_bc_xyzw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """T_ac = T_ab * T_bc for one pose each (frame c in a, from c in b and b in a)."""
    from scipy.spatial.transform import Rotation

    rot_ab = Rotation.from_quat(np.asarray(quat_ab_xyzw, dtype=np.float64))
    pos = np.asarray(pos_ab_m, dtype=np.float64) + rot_ab.apply(np.asarray(pos_bc_m, dtype=np.float64))
    quat = (rot_ab * Rotation.from_quat(np.asarray(quat_bc_xyzw, dtype=np.float64))).as_quat()
    return pos, quat


def invert_pose(pos_ab_m: np.ndarray, quat_ab_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """T_ba from T_ab (one pose, or (N,) poses)."""
    from scipy.spatial.transform import Rotation

    inv = Rotation.from_quat(np.asarray(quat_ab_xyzw, dtype=np.float64)).inv()
    return -inv.apply(np.asarray(pos_ab_m, dtype=np.float64)), inv.as_quat()
