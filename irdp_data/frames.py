"""Frame changes for wrenches and poses. Pure numpy/scipy, no I/O.

Quaternions are x, y, z, w (scipy order) and mean "world from TCP".
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["wrench_tcp_to_world", "wrench_world_to_tcp", "compose_poses"]


def wrench_tcp_to_world(wrench_tcp: np.ndarray, quat_world_tcp_xyzw: np.ndarray) -> np.ndarray:
    """Rotate (N, 6) [F, T] from the TCP frame into world axes with the TCP orientation at the same instant.

    Only the axes change: the torque stays about the TCP point (no lever-arm term), which is what
    the virtual target and the policy use.
    """
    w = np.asarray(wrench_tcp, dtype=np.float64)
    rot = Rotation.from_quat(np.asarray(quat_world_tcp_xyzw, dtype=np.float64))
    return np.concatenate([rot.apply(w[:, :3]), rot.apply(w[:, 3:])], axis=1)


def wrench_world_to_tcp(wrench_world: np.ndarray, quat_world_tcp_xyzw: np.ndarray) -> np.ndarray:
    """Inverse of `wrench_tcp_to_world` (what a wrist sensor reports for a known world wrench)."""
    w = np.asarray(wrench_world, dtype=np.float64)
    rot = Rotation.from_quat(np.asarray(quat_world_tcp_xyzw, dtype=np.float64)).inv()
    return np.concatenate([rot.apply(w[:, :3]), rot.apply(w[:, 3:])], axis=1)


def compose_poses(
    pos_ab_m: np.ndarray, quat_ab_xyzw: np.ndarray, pos_bc_m: np.ndarray, quat_bc_xyzw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """T_ac = T_ab * T_bc for one pose each (frame c in a, from c in b and b in a)."""
    rot_ab = Rotation.from_quat(np.asarray(quat_ab_xyzw, dtype=np.float64))
    pos = np.asarray(pos_ab_m, dtype=np.float64) + rot_ab.apply(np.asarray(pos_bc_m, dtype=np.float64))
    quat = (rot_ab * Rotation.from_quat(np.asarray(quat_bc_xyzw, dtype=np.float64))).as_quat()
    return pos, quat
