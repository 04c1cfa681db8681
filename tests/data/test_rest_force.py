"""Still-stretch detection and the force at rest (irdp_data/rest_force.py)."""

from __future__ import annotations

import numpy as np
import pytest

from irdp_data.compliance import StiffnessParams, adaptive_stiffness
from irdp_data.rest_force import force_at_rest, still_mask, still_runs

IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])


def _path(rate_hz: float, segments: list[tuple[float, float]]):
    """Stamps and positions along x: each segment (duration_s, speed_m_s) in turn."""
    t, x, x0, t0 = [], [], 0.0, 0.0
    for dur, speed in segments:
        ts = t0 + np.arange(int(round(dur * rate_hz))) / rate_hz
        t.append(ts)
        x.append(x0 + speed * (ts - t0))
        x0, t0 = x0 + speed * dur, t0 + dur
    ts, xs = np.concatenate(t), np.concatenate(x)
    pos = np.stack([xs, np.zeros_like(xs), np.zeros_like(xs)], axis=1)
    return (ts * 1e9).astype(np.int64), pos, np.tile(IDENTITY, (len(ts), 1))


def test_still_then_moving_then_still_at_10hz():
    t, pos, quat = _path(10.0, [(2.0, 0.0), (3.0, 0.05), (1.0, 0.0)])
    mask = still_mask(t, pos, quat)
    runs = still_runs(mask)
    assert len(runs) == 2
    assert runs[0][0] == 0 and 15 <= runs[0][1] <= 20  # the first 2 s, less the window into the motion
    assert mask[25] == False  # noqa: E712  (mid motion)
    assert runs[1][1] == len(t)


def test_short_pause_is_not_a_stretch():
    t, pos, quat = _path(100.0, [(1.0, 0.05), (0.3, 0.0), (1.0, 0.05)])
    assert not still_mask(t, pos, quat, min_duration_s=0.5).any()
    assert still_mask(t, pos, quat, min_duration_s=0.1).any()


def test_turning_in_place_is_not_still():
    n = 200
    t = (np.arange(n) * 1e7).astype(np.int64)  # 100 Hz, 2 s
    angle = 0.5 * np.arange(n) / 100.0  # 0.5 rad/s about z
    quat = np.stack([np.zeros(n), np.zeros(n), np.sin(angle / 2), np.cos(angle / 2)], axis=1)
    assert not still_mask(t, np.zeros((n, 3)), quat).any()
    assert still_mask(t, np.zeros((n, 3)), np.tile(IDENTITY, (n, 1))).all()


def test_1khz_quantisation_noise_stays_still():
    rng = np.random.default_rng(0)
    n = 3000
    t = (np.arange(n) * 1e6).astype(np.int64)
    pos = rng.normal(0.0, 2e-5, (n, 3))  # 20 um jitter, 20 mm/s sample to sample
    assert still_mask(t, pos, np.tile(IDENTITY, (n, 1))).mean() > 0.99


def test_force_at_rest_median_and_virtual_target_error():
    t, pos, quat = _path(10.0, [(2.0, 0.0), (3.0, 0.05), (2.0, 0.0)])
    force = np.zeros((len(t), 6))
    force[:, 2] = 2.3
    force[20:50, 2] = 30.0  # a contact while moving does not count
    got = force_at_rest(t, pos, quat, force)
    assert got.force_n == pytest.approx(2.3)
    k = adaptive_stiffness(np.array([2.3, 0, 0]))
    assert got.vt_error_m == pytest.approx(2.3 / float(k))
    assert 0.3e-3 < got.vt_error_m < 0.5e-3
    assert got.n_stretches == 2 and got.rest_s > 3.0
    assert got.exceeds_f_min
    clean = force_at_rest(t, pos, quat, np.zeros((len(t), 3)) + [0.1, 0.0, 0.0])
    assert not clean.exceeds_f_min and clean.vt_error_m == pytest.approx(0.1 / 10000.0)


def test_force_at_its_own_rate():
    t, pos, quat = _path(10.0, [(2.0, 0.0), (3.0, 0.05)])
    ft = np.arange(t[0], t[-1], 1_000_000)  # a 1 kHz sensor
    force = np.zeros((len(ft), 3))
    force[:, 0] = np.where(ft < 1.5e9, 4.9, 40.0)
    got = force_at_rest(t, pos, quat, force, force_t_ns=ft, params=StiffnessParams(f_min_n=1.0))
    assert got.force_n == pytest.approx(4.9)
    assert got.f_min_n == 1.0 and got.exceeds_f_min


def test_nothing_still_gives_nan():
    t, pos, quat = _path(10.0, [(3.0, 0.05)])
    got = force_at_rest(t, pos, quat, np.ones((len(t), 3)))
    assert np.isnan(got.force_n) and got.rest_s == 0.0 and not got.exceeds_f_min
    assert not still_mask(t[:1], pos[:1], quat[:1]).any()
