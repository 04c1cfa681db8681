"""Synchronization of wrench, pose and camera streams onto a fixed-rate grid. Pure numpy, no I/O.

Everything runs on header stamps (int64 ns), never on log times, and it streams: samples are
pushed one at a time in log order and grid rows come out as soon as every stream has data past
them, so memory stays flat however long the recording is.

  StampCleaner     per stream: restores stamp order within a short window (real bags publish
                   in batches, so stamps arrive slightly out of log order), drops repeated stamps
                   and lone stamps far ahead of their neighbours (a corrupt stamp), refuses
                   stamps that go back further than the window or jump over a gap.
  GridSync         the grid (from the first instant all streams have data to the last, at
                   `rate_hz`), pose linear + slerp, wrench linear (optionally a causal mean),
                   camera: the newest frame at or before the grid time, never a later one.

The pure helpers (`grid_times_ns`, `interp_linear`, `slerp`, `interp_pose`, `causal_mean`,
`newest_at_or_before`) are what GridSync uses, exposed for tests and analysis.
"""

from __future__ import annotations

import bisect
import itertools
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "StampRefusal",
    "StreamStats",
    "StampCleaner",
    "GridBatch",
    "GridSync",
    "grid_times_ns",
    "interp_linear",
    "slerp",
    "interp_pose",
    "causal_mean",
    "newest_at_or_before",
]


# --------------------------------------------------------------------------------------------
# Pure helpers


def grid_times_ns(t_start_ns: int, t_end_ns: int, rate_hz: float) -> np.ndarray:
    """Grid instants t_start + k / rate for every k with t <= t_end (int64 ns)."""
    period_ns = round(1e9 / rate_hz)
    if t_end_ns < t_start_ns:
        return np.zeros(0, np.int64)
    n = (t_end_ns - t_start_ns) // period_ns + 1
    return t_start_ns + period_ns * np.arange(n, dtype=np.int64)


def _bracket(t_src_ns: np.ndarray, t_query_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left index i and fraction in [0, 1] with t_src[i] <= t <= t_src[i + 1] (queries inside the range)."""
    if len(t_src_ns) == 1:
        return np.zeros(len(t_query_ns), np.int64), np.zeros(len(t_query_ns))
    i = np.clip(np.searchsorted(t_src_ns, t_query_ns, side="right") - 1, 0, len(t_src_ns) - 2)
    # Differences in int64 first: epoch nanoseconds do not fit a float64 mantissa.
    span = (t_src_ns[i + 1] - t_src_ns[i]).astype(np.float64)
    frac = np.clip((t_query_ns - t_src_ns[i]).astype(np.float64) / span, 0.0, 1.0)
    return i, frac


def interp_linear(t_src_ns: np.ndarray, values: np.ndarray, t_query_ns: np.ndarray) -> np.ndarray:
    """Linear interpolation of (n, d) values at the query stamps (clamped at the ends)."""
    i, frac = _bracket(np.asarray(t_src_ns), np.asarray(t_query_ns))
    v = np.asarray(values, dtype=np.float64)
    if len(v) == 1:
        return np.repeat(v, len(i), axis=0)
    return v[i] + frac[:, None] * (v[i + 1] - v[i])


def slerp(q0_xyzw: np.ndarray, q1_xyzw: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions, row by row, along the short arc."""
    q0 = np.asarray(q0_xyzw, dtype=np.float64)
    q1 = np.asarray(q1_xyzw, dtype=np.float64).copy()
    frac = np.asarray(frac, dtype=np.float64)[:, None]
    dot = np.sum(q0 * q1, axis=1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)  # q and -q are the same rotation: take the short way
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-9  # (almost) the same orientation: lerp is exact enough and avoids 0/0
    safe = np.where(near, 1.0, sin_theta)
    w0 = np.where(near, 1.0 - frac, np.sin((1.0 - frac) * theta) / safe)
    w1 = np.where(near, frac, np.sin(frac * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def interp_pose(
    t_src_ns: np.ndarray, pos_m: np.ndarray, quat_xyzw: np.ndarray, t_query_ns: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Position linear, orientation slerp, at the query stamps. Returns (pos (n, 3), quat (n, 4))."""
    i, frac = _bracket(np.asarray(t_src_ns), np.asarray(t_query_ns))
    pos = np.asarray(pos_m, dtype=np.float64)
    quat = np.asarray(quat_xyzw, dtype=np.float64)
    if len(pos) == 1:
        return np.repeat(pos, len(i), axis=0), np.repeat(quat / np.linalg.norm(quat), len(i), axis=0)
    p = pos[i] + frac[:, None] * (pos[i + 1] - pos[i])
    return p, slerp(quat[i], quat[i + 1], frac)


def causal_mean(t_src_ns: np.ndarray, values: np.ndarray, t_query_ns: np.ndarray, window_ns: int) -> np.ndarray:
    """Mean of the linear interpolant of `values` over [t - window, t] (clipped to the data's start).

    Exact for the piecewise-linear signal: a trapezoid sum over the samples inside each window,
    its ends interpolated. Each row is computed from its own window's samples only (int64 offsets
    from the window's start), so the result does not depend on how much older data the caller
    still holds: the ingest (batches of rows) and the live path (one row at a time, trimmed
    buffers) get the same bits. With window 0 this is plain linear interpolation.
    """
    t_src = np.asarray(t_src_ns)
    t_q = np.asarray(t_query_ns)
    if window_ns <= 0 or len(t_src) == 1:
        return interp_linear(t_src, values, t_q)
    v = np.asarray(values, dtype=np.float64)
    out = np.empty((len(t_q), v.shape[1]))
    for r, t in enumerate(t_q.tolist()):  # ~10 rows a second of data: a loop over rows is cheap
        t_lo = max(t - window_ns, int(t_src[0]))
        if t_lo >= t:
            out[r] = interp_linear(t_src, v, np.array([t], np.int64))[0]
            continue
        inside = slice(int(np.searchsorted(t_src, t_lo, side="right")), int(np.searchsorted(t_src, t, side="left")))
        ends = interp_linear(t_src, v, np.array([t_lo, t], np.int64))
        knot_t = np.concatenate([[0], t_src[inside] - t_lo, [t - t_lo]]).astype(np.float64) * 1e-9
        knot_v = np.concatenate([ends[:1], v[inside], ends[1:]])
        area = np.sum(0.5 * (knot_v[1:] + knot_v[:-1]) * np.diff(knot_t)[:, None], axis=0)
        out[r] = area / ((t - t_lo) * 1e-9)
    return out


def newest_at_or_before(t_src_ns: np.ndarray, t_query_ns: np.ndarray) -> np.ndarray:
    """Index of the newest source stamp <= each query (-1 where there is none): never a later sample."""
    return np.searchsorted(np.asarray(t_src_ns), np.asarray(t_query_ns), side="right") - 1


# --------------------------------------------------------------------------------------------
# Stamp cleaning


class StampRefusal(Exception):
    """A stamp sequence that cannot be repaired; the caller turns it into a TimestampError."""

    def __init__(self, reason: str, t_ns: int) -> None:
        super().__init__(reason)
        self.reason = reason
        self.t_ns = t_ns
        self.kind: str | None = None  # the stream, filled in by whoever knows it


@dataclass
class StreamStats:
    """What one stream looked like, for the sync report."""

    received: int = 0
    kept: int = 0
    duplicates_dropped: int = 0
    reordered: int = 0  # arrived after a later stamp, put back in order
    outliers_dropped: int = 0  # lone stamps far ahead of the stream (the next one carried on from before)
    first_outlier_ns: int | None = None
    max_lateness_ns: int = 0  # how far behind the newest stamp a reordered one arrived
    first_t_ns: int | None = None
    last_t_ns: int | None = None
    min_dt_ns: int | None = None
    max_dt_ns: int = 0

    def report(self) -> dict[str, Any]:
        n, span = self.kept, (self.last_t_ns or 0) - (self.first_t_ns or 0)
        rate_hz = (n - 1) / (span * 1e-9) if n > 1 and span > 0 else 0.0
        nominal_ns = span / (n - 1) if n > 1 else 0.0
        jitter_ns = max(self.max_dt_ns - nominal_ns, nominal_ns - (self.min_dt_ns or 0)) if n > 2 else 0.0
        return {
            "messages": self.received,
            "kept": self.kept,
            "rate_hz": round(rate_hz, 3),
            "duplicates_dropped": self.duplicates_dropped,
            "reordered": self.reordered,
            "outliers_dropped": self.outliers_dropped,
            "first_outlier_ns": self.first_outlier_ns,
            "max_lateness_ms": round(self.max_lateness_ns * 1e-6, 3),
            "max_gap_ms": round(self.max_dt_ns * 1e-6, 3),
            "max_jitter_ms": round(jitter_ns * 1e-6, 3),
            "first_stamp_ns": self.first_t_ns,
            "last_stamp_ns": self.last_t_ns,
        }


class StampCleaner:
    """Streams (t_ns, item) pairs back out in strictly increasing stamp order.

    A stamp is held until the newest stamp seen is `reorder_window_ns` past it, so stamps that
    arrive up to that late are put back in order. A stamp equal to one already seen is a repeat:
    dropped (first one wins). A stamp more than `max_gap_ns` ahead of the newest is a suspect,
    judged by the next one: if that carries on from before the jump, the suspect was a lone
    corrupt stamp and is dropped (counted in `outliers_dropped`; re-sorting the stream around it
    would put its value at the wrong time and drop the real sample there); otherwise the stream
    really jumped. A stamp older than what was already released, or a step between consecutive
    stamps larger than `max_gap_ns`, raises StampRefusal: interpolating across it would invent data.
    """

    def __init__(self, reorder_window_ns: int, max_gap_ns: int) -> None:
        self.reorder_window_ns = reorder_window_ns
        self.max_gap_ns = max_gap_ns
        self.stats = StreamStats()
        # Held samples in stamp order (a deque: in-order arrivals, the common case, are O(1)).
        self._held_t: deque[int] = deque()
        self._held_items: deque[Any] = deque()
        self._released_ns: int | None = None
        self._suspect: tuple[int, Any] | None = None  # a stamp far ahead, until the next one judges it

    def push(self, t_ns: int, item: Any) -> list[tuple[int, Any]]:
        self.stats.received += 1
        out: list[tuple[int, Any]] = []
        if self._suspect is not None:
            s_t, s_item = self._suspect
            self._suspect = None
            if t_ns < s_t - self.max_gap_ns:  # the stream carried on from before the jump
                self._drop_outlier(s_t)
            else:
                out = self._accept(s_t, s_item)
        held_t = self._held_t
        newest = held_t[-1] if held_t else self._released_ns
        if newest is not None and t_ns - newest > self.max_gap_ns:
            self._suspect = (t_ns, item)
            return out
        released = self._accept(t_ns, item)
        return out + released if out else released

    def push_many(self, t_ns: list[int], items: list[Any]) -> tuple[list[int], list[Any]] | None:
        """Many pushes at once, when that is exactly the same as pushing them one by one (stamps
        in order, none a repeat or jump, nothing held back or pending): returns the released
        (stamps, items), the concatenation of what the single pushes would return, with the same
        stats. Returns None and changes nothing otherwise: the caller pushes them one by one."""
        if not t_ns or self._suspect is not None:
            return None
        held_t = self._held_t
        before = [self._released_ns] if self._released_ns is not None else []
        stamps = np.array([*before, *held_t, *t_ns], np.int64)
        steps = np.diff(stamps)
        if len(steps) and not (steps.min() > 0 and steps.max() <= self.max_gap_ns):
            return None
        # In order, no gap: each push appends, and releases up to its stamp minus the window; the
        # pushes together release everything up to the last stamp minus the window.
        all_t = [*held_t, *t_ns]
        all_items = [*self._held_items, *items]
        k = bisect.bisect_right(all_t, all_t[-1] - self.reorder_window_ns)
        st = self.stats
        st.received += len(t_ns)
        out_t, out_items = all_t[:k], all_items[:k]
        self._held_t = deque(all_t[k:])
        self._held_items = deque(all_items[k:])
        if k:
            released = steps[: k - 1 + len(before)]  # each released stamp's step from the one before it
            if self._released_ns is None:
                st.first_t_ns = out_t[0]
            if len(released):
                lo, hi = int(released.min()), int(released.max())
                if st.min_dt_ns is None or lo < st.min_dt_ns:
                    st.min_dt_ns = lo
                if hi > st.max_dt_ns:
                    st.max_dt_ns = hi
            self._released_ns = st.last_t_ns = out_t[-1]
            st.kept += k
        return out_t, out_items

    def _drop_outlier(self, t_ns: int) -> None:
        st = self.stats
        st.outliers_dropped += 1
        if st.first_outlier_ns is None:
            st.first_outlier_ns = t_ns

    def _accept(self, t_ns: int, item: Any) -> list[tuple[int, Any]]:
        held_t = self._held_t
        if not held_t or t_ns > held_t[-1]:
            held_t.append(t_ns)
            self._held_items.append(item)
        else:
            self._insert_late(t_ns, item)
        if held_t[0] > held_t[-1] - self.reorder_window_ns:
            return []
        return self._release(held_t[-1] - self.reorder_window_ns)

    def _insert_late(self, t_ns: int, item: Any) -> None:
        st = self.stats
        held_t = self._held_t
        i = bisect.bisect_left(held_t, t_ns)
        if i < len(held_t) and held_t[i] == t_ns:
            st.duplicates_dropped += 1
            return
        st.reordered += 1
        st.max_lateness_ns = max(st.max_lateness_ns, held_t[-1] - t_ns)
        held_t.insert(i, t_ns)
        self._held_items.insert(i, item)

    def finish(self) -> list[tuple[int, Any]]:
        """Release everything still held (end of the recording). A suspect last stamp has no
        neighbour after it to judge it: it goes through, and the gap check refuses it."""
        out: list[tuple[int, Any]] = []
        if self._suspect is not None:
            out = self._accept(*self._suspect)
            self._suspect = None
        return out + self._release(None)

    def _release(self, up_to_ns: int | None) -> list[tuple[int, Any]]:
        out: list[tuple[int, Any]] = []
        st = self.stats
        held_t, held_items = self._held_t, self._held_items
        while held_t and (up_to_ns is None or held_t[0] <= up_to_ns):
            t_ns = held_t.popleft()
            item = held_items.popleft()
            prev = self._released_ns
            if prev is None:
                st.first_t_ns = t_ns
            else:
                dt = t_ns - prev
                if dt <= 0:
                    if dt == 0:  # a repeat of a stamp already given out
                        st.duplicates_dropped += 1
                        continue
                    raise StampRefusal(
                        f"header stamp goes back {-dt * 1e-9:.6f} s behind one already used, more than the "
                        f"{self.reorder_window_ns * 1e-9:.3f} s reorder window",
                        t_ns,
                    )
                if dt > self.max_gap_ns:
                    raise StampRefusal(
                        f"header stamps jump {dt * 1e-9:.3f} s, more than max_gap_s={self.max_gap_ns * 1e-9:g}",
                        t_ns,
                    )
                if st.min_dt_ns is None or dt < st.min_dt_ns:
                    st.min_dt_ns = dt
                if dt > st.max_dt_ns:
                    st.max_dt_ns = dt
            self._released_ns = t_ns
            st.last_t_ns = t_ns
            st.kept += 1
            out.append((t_ns, item))
        return out


# --------------------------------------------------------------------------------------------
# The grid


@dataclass
class GridBatch:
    """Consecutive grid rows. `frame_ids[r]` names the camera frame of row r; `new_frames` holds
    the handles of frames not given out in an earlier batch (decode each once)."""

    t_ns: np.ndarray  # (n,) int64
    tcp_pos: np.ndarray  # (n, 3) float64
    tcp_quat: np.ndarray  # (n, 4) float64, x y z w
    wrench: np.ndarray  # (n, 6) float64, as the sensor gives it (sign and frame applied later)
    frame_ids: np.ndarray | None = None  # (n,) int64
    new_frames: dict[int, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t_ns)


class _Series:
    """Samples of one numeric stream: appended one by one, read as arrays, trimmed from the front."""

    def __init__(self, width: int) -> None:
        self.t_ns = np.zeros(0, np.int64)
        self.values = np.zeros((0, width))
        self._t_new: list[int] = []
        self._v_new: list[Any] = []

    def append(self, t_ns: int, value: Any) -> None:
        self._t_new.append(t_ns)
        self._v_new.append(value)

    def extend(self, t_ns: list[int], values: list[Any]) -> None:
        self._t_new.extend(t_ns)
        self._v_new.extend(values)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if self._t_new:
            self.t_ns = np.concatenate([self.t_ns, np.asarray(self._t_new, np.int64)])
            self.values = np.concatenate(
                [self.values, np.asarray(self._v_new, np.float64).reshape(len(self._t_new), -1)]
            )
            self._t_new, self._v_new = [], []
        return self.t_ns, self.values

    @property
    def first_ns(self) -> int | None:
        return int(self.t_ns[0]) if len(self.t_ns) else (self._t_new[0] if self._t_new else None)

    @property
    def last_ns(self) -> int | None:
        return self._t_new[-1] if self._t_new else (int(self.t_ns[-1]) if len(self.t_ns) else None)

    def trim_before(self, t_ns: int) -> None:
        """Drop samples not needed for queries at or after t_ns (keeps the one bracketing it)."""
        t, v = self.arrays()
        i = max(int(np.searchsorted(t, t_ns, side="right")) - 1, 0)
        if i:
            self.t_ns, self.values = t[i:], v[i:]


class GridSync:
    """Turns cleaned, increasing streams into grid rows, incrementally.

    Push samples with `add_pose`, `add_wrench`, `add_frame` (stamps strictly increasing per stream,
    e.g. from StampCleaner) and call `pop_ready()` whenever convenient: it returns the grid rows
    that every stream already covers (or None). Rows come out once, in order. The grid starts at
    the first instant all streams have data; because each stream's stamps only grow, a row at
    t <= min(last stamp of each stream) can never change, which is why this works on the fly.
    Until `finish()` (no more samples), a row waits until pose and wrench each have a sample
    strictly after t, so it is always interpolated between the two samples around t, never
    extrapolated to the newest one: a row's bits then do not depend on when it was taken
    (the ingest's batches, the live path's single rows). After `finish()` the rows up to the
    last instant all streams have data come out.
    """

    def __init__(self, rate_hz: float, camera: bool, wrench_mean_ns: int = 0) -> None:
        self.period_ns = round(1e9 / rate_hz)
        self.camera = camera
        self.wrench_mean_ns = wrench_mean_ns
        self._pose = _Series(7)
        self._wrench = _Series(6)
        self._frames: list[tuple[int, int, Any]] = []  # (t_ns, id, handle) not yet superseded
        self._frame_ids = itertools.count()
        self._last_given_id = -1
        self._frame_first_ns: int | None = None
        self._t0_ns: int | None = None
        self._next_k = 0
        self._finished = False
        # sync-report counters for the camera
        self.frames_received = 0
        self.frames_used = 0
        self.rows_repeating_frame = 0
        self.max_frame_age_ns = 0
        self._prev_row_frame = -1

    def add_pose(self, t_ns: int, pos_m: Any, quat_xyzw: Any) -> None:
        self._pose.append(t_ns, (*pos_m, *quat_xyzw))

    def add_wrench(self, t_ns: int, wrench6: Any) -> None:
        self._wrench.append(t_ns, wrench6)

    def add_poses(self, t_ns: list[int], rows7: list[Any]) -> None:
        """add_pose for many samples; rows7 are (x, y, z, qx, qy, qz, qw)."""
        self._pose.extend(t_ns, rows7)

    def add_wrenches(self, t_ns: list[int], wrench6: list[Any]) -> None:
        """add_wrench for many samples."""
        self._wrench.extend(t_ns, wrench6)

    def add_frame(self, t_ns: int, handle: Any) -> None:
        self.frames_received += 1
        if self._frame_first_ns is None:
            self._frame_first_ns = t_ns
        self._frames.append((t_ns, next(self._frame_ids), handle))
        if self._t0_ns is None:
            # Before the grid starts, t0 >= every first stamp seen so far: a frame whose successor
            # is at or before that bound can never be the newest one at a grid time.
            bound = max(t for t in (self._pose.first_ns, self._wrench.first_ns, self._frame_first_ns) if t is not None)
            while len(self._frames) > 1 and self._frames[1][0] <= bound:
                del self._frames[0]

    def finish(self) -> None:
        """No more samples will come: the rows up to the newest stamps become ready."""
        self._finished = True

    @property
    def t0_ns(self) -> int | None:
        return self._t0_ns

    @property
    def rows_emitted(self) -> int:
        return self._next_k

    def _limits(self) -> tuple[int, int] | None:
        firsts = [self._pose.first_ns, self._wrench.first_ns]
        lasts = [self._pose.last_ns, self._wrench.last_ns]
        if self.camera:
            firsts.append(self._frame_first_ns)
            lasts.append(self._frames[-1][0] if self._frames else None)
        if any(t is None for t in firsts):
            return None
        if self._t0_ns is None:
            self._t0_ns = max(firsts)  # type: ignore[type-var]
        if not self._finished:  # pose and wrench need a sample after t (lasts[:2]); a frame at t is final
            lasts[0], lasts[1] = lasts[0] - 1, lasts[1] - 1  # type: ignore[operator]
        return self._t0_ns, min(lasts)  # type: ignore[type-var]

    def pop_ready(self) -> GridBatch | None:
        limits = self._limits()
        if limits is None:
            return None
        t0, t_last = limits
        k_end = (t_last - t0) // self.period_ns + 1 if t_last >= t0 else 0
        if k_end <= self._next_k:
            return None
        t_q = t0 + self.period_ns * np.arange(self._next_k, k_end, dtype=np.int64)
        self._next_k = int(k_end)
        t_p, v_p = self._pose.arrays()
        pos, quat = interp_pose(t_p, v_p[:, :3], v_p[:, 3:], t_q)
        t_w, v_w = self._wrench.arrays()
        wrench = causal_mean(t_w, v_w, t_q, self.wrench_mean_ns)
        batch = GridBatch(t_ns=t_q, tcp_pos=pos, tcp_quat=quat, wrench=wrench)
        t_next = int(t_q[-1]) + self.period_ns
        if self.camera:
            self._select_frames(batch, t_next)
        self._pose.trim_before(t_next)
        self._wrench.trim_before(t_next - self.wrench_mean_ns)
        return batch

    def _select_frames(self, batch: GridBatch, t_next_ns: int) -> None:
        stamps = np.fromiter((f[0] for f in self._frames), np.int64, len(self._frames))
        idx = newest_at_or_before(stamps, batch.t_ns)  # >= 0: the first frame is at or before t0
        ids = np.array([self._frames[i][1] for i in idx], np.int64)
        for i in sorted(set(idx.tolist())):  # not np.unique: numpy 2.4 imports numpy.ma for it (~7 ms)
            t_f, fid, handle = self._frames[i]
            if fid > self._last_given_id:
                batch.new_frames[fid] = handle
                self.frames_used += 1
        self._last_given_id = max(self._last_given_id, int(ids[-1]))
        batch.frame_ids = ids
        prev = np.concatenate([[self._prev_row_frame], ids[:-1]])
        self.rows_repeating_frame += int(np.sum(ids == prev))
        self._prev_row_frame = int(ids[-1])
        self.max_frame_age_ns = max(self.max_frame_age_ns, int(np.max(batch.t_ns - stamps[idx])))
        # Keep only frames that can still be the newest at or before a later grid time.
        keep_from = max(int(newest_at_or_before(stamps, np.array([t_next_ns]))[0]), 0)
        del self._frames[:keep_from]

    def camera_report(self) -> dict[str, Any]:
        return {
            "frames_received": self.frames_received,
            "frames_used": self.frames_used,
            "frames_skipped": self.frames_received - self.frames_used,
            "rows_repeating_frame": self.rows_repeating_frame,
            "max_frame_age_ms": round(self.max_frame_age_ns * 1e-6, 3),
        }
