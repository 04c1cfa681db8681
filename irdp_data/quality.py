"""Data-quality checks of one episode: pure functions over its arrays and its sync report.

Each check returns `Finding`s; a "fail" is what spoils training data (a dead or saturated force
channel, a biased sensor, the same demonstration stored twice), a "warn" is worth a look (dropped
or repeated frames, stamp jitter, a camera slower than the grid, idle stretches, a squashed
image). `irdp-data check` (irdp_data/check.py) reads datasets and recordings and prints them.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from irdp_data.compliance import StiffnessParams, adaptive_stiffness
from irdp_data.rest_force import force_at_rest, rest_warning, still_mask, still_runs

__all__ = [
    "Finding",
    "WRENCH_CHANNELS",
    "dead_channels",
    "saturation",
    "rest_force_finding",
    "idle_stretches",
    "stream_timing",
    "camera_frames",
    "squashed_image",
    "content_digest",
]

WRENCH_CHANNELS = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
SATURATION_MIN_S = 0.05  # a constant extreme held this long is a clipped sensor, not a signal
IDLE_MIN_S = 2.0  # still and without contact this long, inside an episode
JITTER_SHARE = 0.5  # stamp jitter above this share of the period
GAP_PERIODS = 2.5  # a gap of more than this many periods lost messages
ASPECT_TOLERANCE = 0.02
FORCE_FLOOR_PERCENTILE = 5.0  # of |F| over an episode: what the sensor reads in free space


@dataclass(frozen=True)
class Finding:
    check: str
    level: Literal["fail", "warn"]
    message: str
    episode: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"check": self.check, "level": self.level, "episode": self.episode, "message": self.message}


def dead_channels(wrench: np.ndarray, episode: int | None = None) -> list[Finding]:
    """A wrench channel that never changes is a dead sensor or a dropped field: all zero, or constant."""
    w = np.asarray(wrench, np.float64).reshape(len(wrench), -1)
    if len(w) < 2:
        return []
    if not np.any(w):
        return [Finding("dead_channel", "fail", f"the wrench is all zero ({len(w)} samples)", episode)]
    flat = [c for c in range(w.shape[1]) if np.ptp(w[:, c]) == 0.0]
    if not flat:
        return []
    values = ", ".join(f"{WRENCH_CHANNELS[c]}={w[0, c]:g}" for c in flat)
    return [Finding("dead_channel", "fail", f"wrench channel(s) constant over {len(w)} samples: {values}", episode)]


def saturation(t_ns: np.ndarray, wrench: np.ndarray, episode: int | None = None) -> list[Finding]:
    """Runs of a channel held at its extreme value for at least SATURATION_MIN_S: a clipped sensor."""
    t = np.asarray(t_ns, np.int64)
    w = np.asarray(wrench, np.float64).reshape(len(t), -1)
    found = []
    for c in range(w.shape[1]):
        x = w[:, c]
        if len(x) < 3 or np.ptp(x) == 0.0:  # a constant channel is dead_channels' to report
            continue
        extreme = x[np.argmax(np.abs(x))]
        for start, stop in still_runs(x == extreme):
            held_s = (t[stop - 1] - t[start]) * 1e-9
            if stop - start >= 3 and held_s >= SATURATION_MIN_S:
                at_s = (t[start] - t[0]) * 1e-9
                msg = f"{WRENCH_CHANNELS[c]} held at its extreme {extreme:g} for {held_s:.2f} s from {at_s:.2f} s"
                found.append(Finding("saturation", "fail", msg, episode))
                break
    return found


def rest_force_finding(
    t_ns: np.ndarray,
    tcp_pos_m: np.ndarray,
    tcp_quat_xyzw: np.ndarray,
    wrench: np.ndarray,
    params: StiffnessParams,
    episode: int | None = None,
) -> list[Finding]:
    """A biased sensor: the force never falls to zero. A demonstration moves through free space,
    so a force floor (the FORCE_FLOOR_PERCENTILE of |F| over the episode) above ACP's f_min is a
    bias or a tool's weight (fail). Standing still at more than f_min with a floor under it is
    most likely a press on something (warn)."""
    force = _force_norm(wrench)
    floor_n = float(np.percentile(force, FORCE_FLOOR_PERCENTILE)) if len(force) else 0.0
    if floor_n > params.f_min_n:
        k = float(adaptive_stiffness(np.array([floor_n, 0.0, 0.0]), params))
        msg = (
            f"the force never falls below {floor_n:.2f} N ({FORCE_FLOOR_PERCENTILE:g}th percentile of |F|), above "
            f"f_min {params.f_min_n:g} N: sensor bias or tool weight, which puts the virtual target "
            f"{floor_n / k * 1e3:.1f} mm off in free space (irdp-data calibrate-ft, or ingest --wrench-bias auto)"
        )
        return [Finding("force_at_rest", "fail", msg, episode)]
    message = rest_warning(force_at_rest(t_ns, tcp_pos_m, tcp_quat_xyzw, wrench, params=params))
    return [] if message is None else [Finding("force_at_rest", "warn", message, episode)]


def _force_norm(wrench: np.ndarray) -> np.ndarray:
    """|F| of each row of an (N, 3) force or (N, 6) wrench."""
    return np.linalg.norm(np.asarray(wrench, np.float64).reshape(len(wrench), -1)[:, :3], axis=1)


def idle_stretches(
    t_ns: np.ndarray,
    tcp_pos_m: np.ndarray,
    tcp_quat_xyzw: np.ndarray,
    wrench: np.ndarray,
    params: StiffnessParams,
    episode: int | None = None,
) -> list[Finding]:
    """Stretches of IDLE_MIN_S or more in which the TCP stands still out of contact."""
    t = np.asarray(t_ns, np.int64)
    free = _force_norm(wrench) < params.f_max_n
    idle = still_mask(t, tcp_pos_m, tcp_quat_xyzw, min_duration_s=IDLE_MIN_S) & free
    runs = [(a, b) for a, b in still_runs(idle) if (t[b - 1] - t[a]) * 1e-9 >= IDLE_MIN_S]
    if not runs:
        return []
    total_s = sum((t[b - 1] - t[a]) * 1e-9 for a, b in runs)
    first_s = (t[runs[0][0]] - t[0]) * 1e-9
    msg = f"{len(runs)} idle stretch(es) of {total_s:.1f} s in all (still, no contact), the first at {first_s:.1f} s"
    return [Finding("idle", "warn", msg, episode)]


def stream_timing(sync_report: Mapping[str, Any], episode: int | None = None) -> list[Finding]:
    """Repeated, reordered or outlying stamps, gaps and jitter of each stream, from the sync report."""
    found = []
    for kind, s in sync_report.get("streams", {}).items():
        rate = float(s.get("rate_hz") or 0.0)
        period_ms = 1e3 / rate if rate > 0 else float("inf")
        parts = [f"{n} {what}" for what, n in _stamp_faults(s) if n]
        if s.get("max_gap_ms", 0.0) > GAP_PERIODS * period_ms:
            parts.append(f"a gap of {s['max_gap_ms']:.0f} ms at {rate:g} Hz (dropped messages)")
        if s.get("max_jitter_ms", 0.0) > JITTER_SHARE * period_ms:
            parts.append(f"stamp jitter up to {s['max_jitter_ms']:.1f} ms of a {period_ms:.1f} ms period")
        if parts:
            found.append(Finding("stamps", "warn", f"{kind} {s.get('topic', '')}: " + ", ".join(parts), episode))
    return found


def _stamp_faults(stream: Mapping[str, Any]) -> list[tuple[str, int]]:
    return [
        ("repeated stamps dropped", int(stream.get("duplicates_dropped", 0))),
        ("out-of-order stamps", int(stream.get("reordered", 0))),
        ("outlying stamps dropped", int(stream.get("outliers_dropped", 0))),
    ]


def camera_frames(sync_report: Mapping[str, Any], episode: int | None = None) -> list[Finding]:
    """Grid rows that repeat the previous frame: a camera slower than the grid, or dropped frames."""
    cam, grid = sync_report.get("camera"), sync_report.get("grid", {})
    if not cam:
        return []
    rows, repeats = int(grid.get("rows", 0)), int(cam.get("rows_repeating_frame", 0))
    rate = float(sync_report.get("streams", {}).get("camera", {}).get("rate_hz") or 0.0)
    grid_hz = float(grid.get("rate_hz") or 0.0)
    found = []
    if 0.0 < rate < grid_hz:
        found.append(
            Finding("camera", "warn", f"the camera ({rate:g} Hz) is slower than the grid ({grid_hz:g} Hz)", episode)
        )
    if repeats:
        found.append(Finding("camera", "warn", f"{repeats} of {rows} rows repeat the previous frame", episode))
    return found


def squashed_image(source_wh: Any, stored_hw: tuple[int, int] | None, episode: int | None = None) -> list[Finding]:
    """A stored image whose aspect ratio differs from the camera's: resized without keeping it."""
    if not source_wh or stored_hw is None:
        return []
    (sw, sh), (h, w) = source_wh, stored_hw
    if abs((sw / sh) / (w / h) - 1.0) <= ASPECT_TOLERANCE:
        return []
    msg = f"frames of {sw}x{sh} (aspect {sw / sh:.2f}) stored at {w}x{h} (aspect {w / h:.2f}): the image is squashed"
    return [Finding("aspect", "warn", msg, episode)]


def content_digest(arrays: Mapping[str, np.ndarray]) -> str:
    """What an episode holds, independent of the file it came from: pose and wrench, row for row."""
    h = hashlib.sha256()
    for key in ("tcp_pos", "tcp_quat", "wrench_tcp"):
        if key in arrays:
            h.update(np.ascontiguousarray(arrays[key], np.float32).tobytes())
    return h.hexdigest()
