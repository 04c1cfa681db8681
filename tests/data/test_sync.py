"""The pure synchronization layer: grid, interpolation, newest-frame rule, stamp cleaning."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from irdp_data.sync import (
    GridSync,
    StampCleaner,
    StampRefusal,
    causal_mean,
    grid_times_ns,
    interp_linear,
    interp_pose,
    newest_at_or_before,
    slerp,
)

T0 = 1_700_000_000_123_456_789  # epoch nanoseconds: too big for a float64 mantissa
MS = 1_000_000


def test_grid_starts_at_t_start_and_never_passes_t_end():
    g = grid_times_ns(T0, T0 + 1000 * MS, 10.0)
    assert g[0] == T0 and g[-1] == T0 + 1000 * MS and len(g) == 11
    assert np.all(np.diff(g) == 100 * MS)
    assert len(grid_times_ns(T0, T0 + 999 * MS, 10.0)) == 10
    assert len(grid_times_ns(T0, T0 - 1, 10.0)) == 0


def test_linear_interpolation_is_exact_on_lines_at_epoch_stamps():
    t = T0 + np.array([0, 3, 10, 11, 40]) * MS
    v = np.stack([(t - T0) * 1e-9 * 2.0 + 1.0, -(t - T0) * 1e-9], axis=1)
    q = T0 + np.array([0, 1, 7, 10, 25, 40]) * MS
    expected = np.stack([(q - T0) * 1e-9 * 2.0 + 1.0, -(q - T0) * 1e-9], axis=1)
    np.testing.assert_allclose(interp_linear(t, v, q), expected, atol=1e-12)
    # A one-nanosecond step is resolved (a float64 conversion of epoch ns would lose it).
    np.testing.assert_allclose(interp_linear(t[:2], v[:2], np.array([T0 + 1])), [[1.0 + 2e-9, -1e-9]], atol=1e-15)


def test_slerp_matches_scipy_and_takes_the_short_arc():
    r = Rotation.random(2, random_state=3)
    frac = np.linspace(0, 1, 9)
    ref = Slerp([0, 1], r)(frac)
    q0 = np.repeat(r[0].as_quat()[None], 9, axis=0)
    q1 = np.repeat(-r[1].as_quat()[None], 9, axis=0)  # the other sign of the same rotation
    ours = Rotation.from_quat(slerp(q0, q1, frac))
    np.testing.assert_allclose((ours * ref.inv()).magnitude(), 0.0, atol=1e-9)
    same = slerp(q0[:2], q0[:2], np.array([0.0, 0.5]))  # identical ends: no 0/0
    np.testing.assert_allclose(same, q0[:2])


def test_pose_interpolation_on_a_constant_rate_rotation():
    t = T0 + np.arange(0, 1001, 20) * MS
    s = (t - T0) * 1e-9
    pos = np.stack([0.1 * s, np.sin(s), np.zeros_like(s)], axis=1)
    quat = Rotation.from_rotvec(np.outer(s * 1.2, [0, 0, 1])).as_quat()
    q = T0 + np.array([5, 333, 999]) * MS
    p, qq = interp_pose(t, pos, quat, q)
    sq = (q - T0) * 1e-9
    np.testing.assert_allclose(p[:, 0], 0.1 * sq, atol=1e-12)
    angle = Rotation.from_quat(qq).as_rotvec()[:, 2]
    np.testing.assert_allclose(angle, 1.2 * sq, atol=1e-9)  # slerp is exact for a constant-rate turn


def test_causal_mean_is_the_mean_over_the_past_window():
    t = T0 + np.arange(0, 101) * MS
    v = ((t - T0) * 1e-9)[:, None] * np.array([[1.0, -3.0]])  # ramps
    q = T0 + np.array([50, 100]) * MS
    m = causal_mean(t, v, q, 20 * MS)
    # The mean of a ramp over [t - w, t] is its value at t - w/2: causal, so it lags by w/2.
    np.testing.assert_allclose(m, (((q - T0) * 1e-9) - 0.010)[:, None] * [[1.0, -3.0]], atol=1e-12)
    np.testing.assert_allclose(causal_mean(t, v, q, 0), interp_linear(t, v, q))
    # At the start the window is clipped to the data.
    np.testing.assert_allclose(causal_mean(t, v, np.array([T0 + 4 * MS]), 20 * MS), [[0.002, -0.006]], atol=1e-12)


def test_newest_at_or_before_never_takes_a_later_sample():
    t = T0 + np.array([0, 33, 66, 100]) * MS
    q = T0 + np.array([-1, 0, 32, 33, 65, 99, 100, 500]) * MS
    assert newest_at_or_before(t, q).tolist() == [-1, 0, 0, 1, 1, 2, 3, 3]


def test_cleaner_restores_order_within_the_window_and_drops_repeats():
    c = StampCleaner(reorder_window_ns=30 * MS, max_gap_ns=500 * MS)
    arrivals = [0, 10, 30, 20, 20, 40, 25, 50, 90, 100, 150]  # 20 repeats; 20 and 25 arrive late
    out = []
    for t in arrivals:
        out += c.push(T0 + t * MS, f"m{t}")
    out += c.finish()
    stamps = [(t - T0) // MS for t, _ in out]
    assert stamps == [0, 10, 20, 25, 30, 40, 50, 90, 100, 150]
    assert [m for _, m in out][2] == "m20"  # the first of the repeated stamps wins
    r = c.stats.report()
    assert r["duplicates_dropped"] == 1 and r["reordered"] == 2 and r["max_lateness_ms"] == 15.0
    assert r["max_gap_ms"] == 50.0 and r["kept"] == 10 and r["messages"] == 11


def test_cleaner_refuses_stamps_far_in_the_past_and_jumps():
    c = StampCleaner(reorder_window_ns=10 * MS, max_gap_ns=200 * MS)
    for t in (0, 10, 20, 30, 40):
        c.push(T0 + t * MS, None)
    with pytest.raises(StampRefusal, match="goes back") as err:
        c.push(T0 + 5 * MS, None)
    assert err.value.t_ns == T0 + 5 * MS
    c = StampCleaner(reorder_window_ns=10 * MS, max_gap_ns=200 * MS)
    c.push(T0, None)
    with pytest.raises(StampRefusal, match="jump") as err:
        c.push(T0 + 900 * MS, None)
        c.finish()
    assert err.value.t_ns == T0 + 900 * MS


def _collect(sync: GridSync, finish: bool = False):
    if finish:
        sync.finish()
    batches = []
    while (b := sync.pop_ready()) is not None:
        batches.append(b)
    return batches


def test_grid_sync_streams_rows_and_picks_the_newest_frame():
    sync = GridSync(rate_hz=10.0, camera=True)
    # Camera 30 Hz from 0.010 s, pose 500 Hz from 0.050 s, wrench 1 kHz from 0, all until ~2 s.
    events = []
    events += [(T0 + 10 * MS + k * 33_333_333, "camera", k) for k in range(60)]
    events += [(T0 + 50 * MS + k * 2 * MS, "pose", k) for k in range(975)]
    events += [(T0 + k * MS, "wrench", k) for k in range(2001)]
    events.sort()
    batches = []
    for t, kind, k in events:
        s = (t - T0) * 1e-9
        if kind == "camera":
            sync.add_frame(t, ("frame", t))
        elif kind == "pose":
            sync.add_pose(t, (s, 2 * s, 0.0), (0.0, 0.0, 0.0, 1.0))
        else:
            sync.add_wrench(t, (s, 0, 0, 0, 0, -s))
        if k % 7 == 0:
            batches += _collect(sync)
    batches += _collect(sync, finish=True)
    t_grid = np.concatenate([b.t_ns for b in batches])
    assert t_grid[0] == T0 + 50 * MS  # the first instant all streams have data
    last_cam = T0 + 10 * MS + 59 * 33_333_333
    assert t_grid[-1] <= min(last_cam, T0 + 50 * MS + 974 * 2 * MS) and len(t_grid) == 20
    assert np.all(np.diff(t_grid) == 100 * MS)
    s = (t_grid - T0) * 1e-9
    pos = np.concatenate([b.tcp_pos for b in batches])
    np.testing.assert_allclose(pos[:, 1], 2 * s, atol=1e-12)
    wrench = np.concatenate([b.wrench for b in batches])
    np.testing.assert_allclose(wrench[:, 0], s, atol=1e-12)
    # Camera: each row's frame is the newest at or before the row's time; each frame given out once.
    frames = {}
    for b in batches:
        assert not set(b.new_frames) & set(frames)
        frames.update(b.new_frames)
    ids = np.concatenate([b.frame_ids for b in batches])
    cam_t = T0 + 10 * MS + np.arange(60) * 33_333_333
    for t, fid in zip(t_grid, ids):
        t_frame = frames[fid][1]
        assert t_frame <= t and t_frame == cam_t[newest_at_or_before(cam_t, np.array([t]))[0]]
    rep = sync.camera_report()
    assert rep["frames_used"] == len(frames) == len(set(ids.tolist())) == 20
    assert rep["max_frame_age_ms"] < 33.34


def test_grid_sync_slow_camera_repeats_frames_and_waits_for_late_streams():
    sync = GridSync(rate_hz=10.0, camera=True)
    # A 4 Hz camera: grid rows reuse a frame. Pose arrives later in log order but stamped earlier.
    for k in range(9):
        sync.add_frame(T0 + k * 250 * MS, k)
        assert sync.pop_ready() is None  # no pose yet: nothing can come out
    for k in range(0, 2001, 10):
        sync.add_wrench(T0 + k * MS, (0.0,) * 6)
    for k in range(0, 2001, 20):
        sync.add_pose(T0 + 100 * MS + k * MS, (0, 0, 0), (0, 0, 0, 1))
    batches = _collect(sync, finish=True)
    ids = np.concatenate([b.frame_ids for b in batches])
    frames = {fid: h for b in batches for fid, h in b.new_frames.items()}
    t_grid = np.concatenate([b.t_ns for b in batches])
    assert t_grid[0] == T0 + 100 * MS and t_grid[-1] == T0 + 2000 * MS
    expected = ((t_grid - T0) // (250 * MS)).tolist()
    assert [frames[i] for i in ids] == expected
    assert sync.camera_report()["rows_repeating_frame"] == len(ids) - len(set(expected))


def test_grid_sync_without_camera_and_with_a_wrench_mean():
    sync = GridSync(rate_hz=20.0, camera=False, wrench_mean_ns=20 * MS)
    for k in range(0, 1001):
        t = T0 + k * MS
        sync.add_wrench(t, (k * 1e-3,) * 6)
        if k % 4 == 0:
            sync.add_pose(t, (0, 0, 0), (0, 0, 0, 1))
    b = _collect(sync, finish=True)
    t_grid = np.concatenate([x.t_ns for x in b])
    w = np.concatenate([x.wrench for x in b])
    assert len(t_grid) == 21 and all(x.frame_ids is None for x in b)
    s = (t_grid - T0) * 1e-9
    np.testing.assert_allclose(w[1:, 0], s[1:] - 0.010, atol=1e-12)  # lags by half the window


def test_cleaner_drops_a_lone_stamp_far_ahead_but_refuses_a_real_jump():
    c = StampCleaner(reorder_window_ns=10 * MS, max_gap_ns=200 * MS)
    out = []
    for t in (0, 10, 20, 2020, 30, 40, 50, 2030):  # 2020: a corrupt stamp; 2030 the last one, a jump
        out += c.push(T0 + t * MS, t)
    assert c.stats.outliers_dropped == 1 and c.stats.first_outlier_ns == T0 + 2020 * MS
    assert [item for _, item in out] == [0, 10, 20, 30, 40]
    assert c.stats.reordered == 0
    with pytest.raises(StampRefusal, match="jump"):
        c.finish()  # a jump at the very end has nothing after it to judge it: refused
    c = StampCleaner(reorder_window_ns=10 * MS, max_gap_ns=200 * MS)
    with pytest.raises(StampRefusal, match="jump"):
        for t in (0, 10, 20, 2020, 2030, 2040):  # the clock really jumped: the stream carries on from there
            c.push(T0 + t * MS, t)
