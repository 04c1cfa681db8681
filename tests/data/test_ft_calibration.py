"""Bias / tool-gravity identification, compensation and sensor-to-TCP transport (irdp_data/ft_calibration.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irdp_data.errors import ConfigError
from irdp_data.ft_calibration import (
    FtCalibration,
    Mount,
    compensate,
    count_orientations,
    from_tcp,
    gravity_wrench,
    identify,
    mount_from_offset,
    sensor_rotations,
    to_tcp,
)

sys.path.insert(0, str(Path(__file__).parent))  # recording_factory

TRUTH = FtCalibration(bias=(1.2, -0.7, 2.3, 0.05, -0.03, 0.02), tool_mass_kg=0.45, tool_com_m=(0.004, -0.006, 0.035))


def _readings(rotations: Rotation, cal: FtCalibration, noise_n: float = 0.0, seed: int = 0):
    """Readings at each rotation; noise noise_n [N] on the force, a fortieth of it [N m] on the torque."""
    r_ws = rotations.as_matrix()
    w = gravity_wrench(r_ws, cal.tool_mass_kg, np.array(cal.tool_com_m)) + np.array(cal.bias)
    rng = np.random.default_rng(seed)
    return w + rng.normal(0.0, 1.0, w.shape) * noise_n * np.array([1, 1, 1, 0.025, 0.025, 0.025]), r_ws


def test_gravity_reads_down_in_world_axes():
    w = gravity_wrench(np.eye(3)[None], 1.0, np.array([0.0, 0.1, 0.0]))
    np.testing.assert_allclose(w[0, :3], [0, 0, -9.81])
    np.testing.assert_allclose(w[0, 3:], np.cross([0, 0.1, 0], [0, 0, -9.81]))
    upside_down = Rotation.from_euler("x", np.pi).as_matrix()[None]  # sensor z points down
    np.testing.assert_allclose(gravity_wrench(upside_down, 1.0, np.zeros(3))[0, :3], [0, 0, 9.81], atol=1e-12)


def test_identify_recovers_truth_from_six_poses_with_noise():
    poses = Rotation.from_euler(
        "xyz", [[0, 0, 0], [0.6, 0, 0], [-0.6, 0, 0], [0, 0.6, 0], [0, -0.6, 0], [0.4, 0.4, 1.0]]
    )
    rots = Rotation.concatenate([poses[i] for i in np.repeat(np.arange(6), 50)])
    w, r_ws = _readings(rots, TRUTH, noise_n=0.05)
    got = identify(w, r_ws)
    assert got.n_orientations == 6 and not got.bias_only
    assert got.calibration.tool_mass_kg == pytest.approx(0.45, abs=0.01)
    np.testing.assert_allclose(got.calibration.bias[:3], TRUTH.bias[:3], atol=0.02)
    np.testing.assert_allclose(got.calibration.bias[3:], TRUTH.bias[3:], atol=0.005)
    np.testing.assert_allclose(got.calibration.tool_com_m, TRUTH.tool_com_m, atol=0.003)
    assert 0.05 < got.rms_force_n < 0.15 and got.condition < 20
    clean = compensate(w, r_ws, got.calibration)
    assert np.abs(clean[:, :3]).max() < 0.3


def test_two_orientations_are_refused_and_bias_only_with_known_mass():
    rots = Rotation.from_euler("x", np.repeat([0.0, 0.5], 20)[:, None])
    w, r_ws = _readings(rots, TRUTH)
    assert count_orientations(r_ws) == 2
    with pytest.raises(ConfigError, match="need at least 3"):
        identify(w, r_ws)
    one = Rotation.from_euler("z", np.linspace(0, 3, 30)[:, None])  # turning about gravity: one orientation
    w1, r1 = _readings(one, TRUTH)
    assert count_orientations(r1) == 1
    got = identify(w1, r1, tool_mass_kg=0.45, tool_com_m=TRUTH.tool_com_m)
    assert got.bias_only
    np.testing.assert_allclose(got.calibration.bias, TRUTH.bias, atol=1e-9)


def test_transport_moves_torque_to_tcp_and_back():
    mount = mount_from_offset([0.0, 0.0, 0.087, *Rotation.from_euler("z", 0.3).as_quat()])
    f_tcp = np.array([[0.0, 0.0, 5.0, 0.0, 0.0, 0.0], [1.0, 2.0, 0.0, 0.1, 0.0, 0.0]])
    w_s = from_tcp(f_tcp, mount)
    # a force along the tool axis through the TCP has no torque at a sensor on that axis
    np.testing.assert_allclose(w_s[0, 3:], 0.0, atol=1e-12)
    # a sideways force at the TCP 8.7 cm below the sensor: torque r x F at the sensor
    r_st = Rotation.from_quat(mount.tcp_quat_xyzw)
    expected_t = r_st.apply([0.1, 0, 0]) + np.cross([0, 0, 0.087], r_st.apply([1.0, 2.0, 0.0]))
    np.testing.assert_allclose(w_s[1, 3:], expected_t, atol=1e-12)
    np.testing.assert_allclose(to_tcp(w_s, mount), f_tcp, atol=1e-12)
    assert Mount().is_identity and not mount.is_identity


def test_sensor_rotations_compose_with_the_mount():
    mount = mount_from_offset([0, 0, 0.1, *Rotation.from_euler("y", 0.5).as_quat()])
    q_wt = Rotation.from_euler("x", 0.2)
    r_ws = sensor_rotations(q_wt.as_quat()[None], mount)[0]
    np.testing.assert_allclose(r_ws, (q_wt * Rotation.from_quat(mount.tcp_quat_xyzw).inv()).as_matrix(), atol=1e-12)


def test_bad_values_are_config_errors():
    with pytest.raises(ConfigError, match="bias"):
        FtCalibration(bias=(0.0, 1.0))
    with pytest.raises(ConfigError, match="mass"):
        FtCalibration(tool_mass_kg=-1.0)
    with pytest.raises(ConfigError, match="sensor_offset"):
        mount_from_offset([0.0, 1.0])


def test_recompute_with_a_calibration_equals_ingesting_with_it(tmp_path):
    """`irdp-data recompute --ft-calibration` on a plain dataset gives what the ingest with it stores."""
    from recording_factory import write_recording

    from irdp_data.cli import main
    from irdp_data.store import open_dataset

    rec = tmp_path / "r.mcap"
    write_recording(rec, duration_s=1.5, camera=None)
    ft = tmp_path / "ft.yaml"
    ft.write_text(
        "ft_calibration:\n  bias: [0.5, -0.2, 1.0, 0.01, 0.02, -0.01]\n  tool_mass_kg: 0.3\n  tool_com_m: [0, 0.01, 0.04]\n"
    )
    ingest = ["ingest", str(rec), "--no-camera", "--no-progress", "--sensor-offset", "0,0,0.05", "--out"]
    assert main([*ingest, str(tmp_path / "direct.zarr"), "--ft-calibration", str(ft)]) == 0
    assert main([*ingest, str(tmp_path / "later.zarr")]) == 0
    assert main(["recompute", str(tmp_path / "later.zarr"), "--ft-calibration", str(ft)]) == 0
    direct, later = (open_dataset(tmp_path / f"{n}.zarr") for n in ("direct", "later"))
    for key in ("wrench_tcp", "wrench_world", "stiffness", "virtual_target"):
        np.testing.assert_allclose(later.episode(0)[key], direct.episode(0)[key], rtol=1e-5, atol=2e-5, err_msg=key)
    assert later.episode_info(0)["wrench"]["ft_calibration"]["tool_mass_kg"] == 0.3
    # a second recompute replaces the correction instead of stacking it
    assert main(["recompute", str(tmp_path / "later.zarr"), "--ft-calibration", str(ft)]) == 0
    np.testing.assert_allclose(
        open_dataset(tmp_path / "later.zarr").episode(0)["wrench_tcp"], direct.episode(0)["wrench_tcp"], atol=2e-5
    )


def _mounted_recording(path, with_static: bool):
    """A TransformStamped TCP pose (base -> tool0), a sensor "ft" whose /tf_static places it on the
    flange turned and offset from the tool, and its reading of a constant contact wrench at the TCP."""
    from irdp_data.writers import RecordingWriter

    flange_tool = (np.array([0.0, 0.0, 0.1]), Rotation.from_euler("z", 90, degrees=True))
    flange_ft = (np.array([0.01, 0.0, 0.02]), Rotation.from_euler("x", 180, degrees=True))
    # the TCP in the sensor frame, composed here with scipy: T_ft_tool = T_flange_ft^-1 T_flange_tool
    r_st = flange_ft[1].inv() * flange_tool[1]
    r = flange_ft[1].inv().apply(flange_tool[0] - flange_ft[0])
    w_tcp = np.array([1.0, 2.0, -5.0, 0.1, 0.0, 0.05])
    f_s = r_st.apply(w_tcp[:3])
    reading = np.concatenate([f_s, r_st.apply(w_tcp[3:]) + np.cross(r, f_s)])
    t0 = 1_700_000_000 * 10**9
    with RecordingWriter(path) as w:
        if with_static:
            statics = [(p, q.as_quat(), "flange", c) for (p, q), c in ((flange_tool, "tool0"), (flange_ft, "ft"))]
            w.write_tf(t0, t0, statics, topic="/tf_static")
        for k in range(200):
            t = t0 + k * 10_000_000
            quat = Rotation.from_euler("y", 0.2 * k / 200).as_quat()
            w.write_transform("/ee", t, t + 1000, [0.3, 0.0, 0.4 + 0.001 * k], quat, "base", "tool0")
            w.write_wrench("/ft", t, t + 1000, reading, "ft")
    return w_tcp, r


def test_the_wrench_is_moved_to_the_tcp_through_tf(tmp_path):
    from irdp_data.ingest import ingest_file
    from irdp_data.ingest_config import IngestConfig
    from irdp_data.store import DatasetWriter, open_dataset

    for with_static in (True, False):
        rec = tmp_path / f"m{with_static}.mcap"
        w_tcp, r = _mounted_recording(rec, with_static)
        with DatasetWriter(tmp_path / f"m{with_static}.zarr") as w:
            report = ingest_file(rec, w, IngestConfig(no_camera=True), progress=False)
        ds = open_dataset(tmp_path / f"m{with_static}.zarr")
        mount = ds.episode_info(0)["wrench"]["sensor_to_tcp"]
        if with_static:
            assert mount["source"] == "tf ft -> tool0"
            np.testing.assert_allclose(mount["tcp_pos_m"], r, atol=1e-12)
            np.testing.assert_allclose(
                ds.episode(0)["wrench_tcp"], np.tile(w_tcp, (len(ds.episode(0)["wrench_tcp"]), 1)), atol=1e-5
            )
        else:  # no transform to find: said, and the torque stays about the sensor
            assert mount["source"] == "none"
            assert any("'ft'" in line and "no fixed TF path" in line and "'tool0'" in line for line in report.warnings)
            assert np.abs(ds.episode(0)["wrench_tcp"][:, :3] - w_tcp[:3]).max() > 1.0
