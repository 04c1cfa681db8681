"""The force a sensor reads while the robot stands still: what bias and tool weight look like.

Pure numpy, no I/O. A still stretch is a run of samples in which the TCP moves slower than
`max_speed_m_s` and turns slower than `max_ang_speed_rad_s`, lasting at least `min_duration_s`.
Speeds are taken over windows of at least `window_s` so that a 1 kHz pose stream's quantisation
noise does not read as motion. In free space the contact wrench is zero, so the median |F| over
still stretches is what an uncompensated sensor adds everywhere; ACP turns it into a virtual
target |F| / k(|F|) away from the TCP (irdp_data/compliance.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from irdp_data.compliance import StiffnessParams, adaptive_stiffness

__all__ = ["RestForce", "still_mask", "still_runs", "force_at_rest", "rest_warning"]

MAX_SPEED_M_S = 0.005
MAX_ANG_SPEED_RAD_S = 0.05
MIN_DURATION_S = 0.5
WINDOW_S = 0.1


@dataclass(frozen=True)
class RestForce:
    """Force at rest over an episode or a recording; NaN force when nothing was still."""

    force_n: float  # median |F| over the still samples
    rest_s: float  # total duration of the still stretches
    n_stretches: int
    vt_error_m: float  # |F| / k(|F|): how far ACP puts the virtual target in free space
    f_min_n: float  # the f_min it was judged against

    @property
    def exceeds_f_min(self) -> bool:
        return bool(np.isfinite(self.force_n) and self.force_n > self.f_min_n)


def _window_ends(t_ns: np.ndarray, window_s: float) -> np.ndarray:
    """For each sample i, the first j > i with t_j >= t_i + window (clipped to the last sample)."""
    j = np.searchsorted(t_ns, t_ns + int(window_s * 1e9), side="left")
    return np.clip(np.maximum(j, np.arange(len(t_ns)) + 1), 0, len(t_ns) - 1)


def _moving(t_ns, pos_m, quat_xyzw, max_speed_m_s, max_ang_speed_rad_s, window_s) -> np.ndarray:
    n = len(t_ns)
    i = np.arange(n)
    j = _window_ends(t_ns, window_s)
    dt_s = np.maximum((t_ns[j] - t_ns[i]) * 1e-9, 1e-9)
    speed = np.linalg.norm(pos_m[j] - pos_m[i], axis=1) / dt_s
    q = quat_xyzw / np.linalg.norm(quat_xyzw, axis=1, keepdims=True)
    dot = np.clip(np.abs(np.sum(q[j] * q[i], axis=1)), 0.0, 1.0)
    ang_speed = 2.0 * np.arccos(dot) / dt_s
    fast = ((speed > max_speed_m_s) | (ang_speed > max_ang_speed_rad_s)) & (j > i)
    # every sample inside a fast window moves: +1 at its start, -1 past its end
    marks = np.zeros(n + 1, np.int64)
    np.add.at(marks, i[fast], 1)
    np.add.at(marks, j[fast] + 1, -1)
    return np.cumsum(marks[:n]) > 0


def still_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index pairs of the True runs of a boolean array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def still_mask(
    t_ns: np.ndarray,
    tcp_pos_m: np.ndarray,
    tcp_quat_xyzw: np.ndarray,
    *,
    max_speed_m_s: float = MAX_SPEED_M_S,
    max_ang_speed_rad_s: float = MAX_ANG_SPEED_RAD_S,
    min_duration_s: float = MIN_DURATION_S,
    window_s: float = WINDOW_S,
) -> np.ndarray:
    """True where the TCP stands still, in runs lasting at least `min_duration_s` (stamps sorted)."""
    t = np.asarray(t_ns, np.int64)
    if len(t) < 2:
        return np.zeros(len(t), bool)
    pos = np.asarray(tcp_pos_m, np.float64).reshape(len(t), 3)
    quat = np.asarray(tcp_quat_xyzw, np.float64).reshape(len(t), 4)
    still = ~_moving(t, pos, quat, max_speed_m_s, max_ang_speed_rad_s, window_s)
    for start, stop in still_runs(still):
        if (t[stop - 1] - t[start]) * 1e-9 < min_duration_s:
            still[start:stop] = False
    return still


def _at_stamps(pose_t_ns: np.ndarray, mask: np.ndarray, t_ns: np.ndarray) -> np.ndarray:
    """A pose-rate mask at other stamps: still when the pose samples on both sides are still."""
    hi = np.clip(np.searchsorted(pose_t_ns, t_ns, side="left"), 0, len(pose_t_ns) - 1)
    lo = np.clip(hi - 1, 0, len(pose_t_ns) - 1)
    inside = (t_ns >= pose_t_ns[0]) & (t_ns <= pose_t_ns[-1])
    return mask[hi] & np.where(t_ns == pose_t_ns[hi], True, mask[lo]) & inside


def force_at_rest(
    t_ns: np.ndarray,
    tcp_pos_m: np.ndarray,
    tcp_quat_xyzw: np.ndarray,
    force_n: np.ndarray,
    *,
    force_t_ns: np.ndarray | None = None,
    params: StiffnessParams = StiffnessParams(),
    **still_kwargs: float,
) -> RestForce:
    """Median |F| over the still stretches of one episode or recording.

    `force_n` is (N, 3) or a (N, 6) wrench (its first three columns are the force). It is
    sampled at the pose stamps `t_ns`, or at its own `force_t_ns` (a sensor faster than the pose).
    """
    t = np.asarray(t_ns, np.int64)
    mask = still_mask(t, tcp_pos_m, tcp_quat_xyzw, **still_kwargs)
    f = np.asarray(force_n, np.float64)
    f = f.reshape(len(f), -1)[:, :3]
    ft = t if force_t_ns is None else np.asarray(force_t_ns, np.int64)
    f_mask = mask if force_t_ns is None else _at_stamps(t, mask, ft)
    runs = still_runs(mask)
    rest_s = float(sum((t[b - 1] - t[a]) * 1e-9 for a, b in runs))
    if not f_mask.any():
        return RestForce(float("nan"), rest_s, len(runs), float("nan"), params.f_min_n)
    f_rest = float(np.median(np.linalg.norm(f[f_mask], axis=1)))
    k = float(adaptive_stiffness(np.array([f_rest, 0.0, 0.0]), params))
    return RestForce(f_rest, rest_s, len(runs), f_rest / k, params.f_min_n)


def rest_warning(rest: RestForce) -> str | None:
    """The one-line warning for a force at rest above f_min, else None (docs/sensor.md)."""
    if not rest.exceeds_f_min:
        return None
    return (
        f"force at rest {rest.force_n:.2f} N (median over {rest.rest_s:.1f} s standing still) exceeds "
        f"f_min {rest.f_min_n:g} N: unless the tool was pressing on something, that is sensor bias or tool "
        f"weight, and ACP puts the virtual target {rest.vt_error_m * 1e3:.1f} mm off in free space "
        "(irdp-data calibrate-ft, or ingest --wrench-bias auto)"
    )
