"""Wrench sign and frame: pressing on the table gives +z in the world, rotated right into the TCP frame."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from irdp_data.frames import wrench_tcp_to_world
from pipelines.sim.env import make_env
from pipelines.sim.scene import FINGER_LATERAL_STIFFNESS_N_PER_M, FINGER_STIFFNESS_N_PER_M, TIP_RADIUS_M
from pipelines.sim.tasks.base import tool_quat


def _press(env, quat, depth_m):
    """Hold the tool over free table, `depth_m` below first contact, until it settles."""
    env.reset(0)
    # The tip sphere's lowest point along -z, for this orientation, is the TCP point minus the radius.
    above = np.array([0.15, 0.1, TIP_RADIUS_M + 0.03])
    for _ in range(4):
        env.step(above, quat)
    target = above - np.array([0.0, 0.0, 0.03 + depth_m])
    for _ in range(8):
        res = env.step(target, quat)
    return res


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0])
def test_pressing_down_on_the_table(tilt_deg):
    env = make_env("hole_insert", seed=0, image_size=(32, 32))
    rot = Rotation.from_euler("x", np.deg2rad(tilt_deg)) * Rotation.from_quat(tool_quat())
    res = _press(env, rot.as_quat(), depth_m=0.008)
    obs = res.obs
    assert Rotation.from_quat(obs.tcp_quat_xyzw).approx_equal(rot, atol=1e-9)
    # The table pushes the fingertip up: +z in the world; sideways only what friction can hold.
    f_true = env.true_wrench_world()[:3]
    assert f_true[2] > 2.0
    assert np.linalg.norm(f_true[:2]) <= 0.75 * f_true[2]
    # The sensor reports it in the TCP frame (z along the tool, pointing down): rotated by the known tilt.
    f_tcp = obs.wrench_tcp[-10:, :3].mean(axis=0)
    np.testing.assert_allclose(f_tcp, rot.inv().apply(f_true), atol=0.3)  # bias + noise
    assert f_tcp[2] < -0.5 * f_true[2]
    # And the toolkit's own conversion brings it back to world +z.
    f_world = wrench_tcp_to_world(obs.wrench_tcp, obs.tcp_quat_xyzw)[-10:, :3].mean(axis=0)
    np.testing.assert_allclose(f_world, f_true, atol=0.3)


def test_contact_wrench_matches_the_fingertip_spring():
    """At rest the contact force on the fingertip equals its spring force (independent of the contact code)."""
    env = make_env("hole_insert", seed=0, image_size=(32, 32))
    res = _press(env, tool_quat(), depth_m=0.01)
    for _ in range(5):
        res = env.step(res.cmd_pos_m, res.cmd_quat_xyzw)
    world = env.true_wrench_world()
    rot = Rotation.from_quat(res.obs.tcp_quat_xyzw)
    q = env.data.qpos[[env.model.jnt_qposadr[env.model.joint(f"finger_{a}").id] for a in "xyz"]]
    k = np.array([FINGER_LATERAL_STIFFNESS_N_PER_M] * 2 + [FINGER_STIFFNESS_N_PER_M])
    spring_tcp = -k * q  # the spring pulls the fingertip back to rest
    np.testing.assert_allclose(rot.inv().apply(world[:3]), -spring_tcp, rtol=0.05, atol=0.05)
    assert world[2] > 4.0


# -- an uncompensated sensor with known parameters: calibration and ingest recover the truth -----

SENSOR_FLAGS = ("1.5,-0.8,2.2,0.05,-0.03,0.02", 0.35, "0.003,-0.004,0.03", "0,0,0.06")


@pytest.fixture(scope="module")
def sensor_recordings(tmp_path_factory):
    """The tare routine and a demonstration through the biased sensor, and the clean demonstration (seed 3)."""
    from pipelines.sim.record import episode_path, record_episode
    from pipelines.sim.sensor import parse_sensor

    out = tmp_path_factory.mktemp("sensor")
    env = make_env("hole_insert", seed=0, image_size=(32, 32), camera_rate_hz=30)
    sensor = parse_sensor(*SENSOR_FLAGS, env.model.geom("sensor").pos)
    paths = {}
    for name, kw in (("tare", {"sensor": sensor, "tare": True}), ("biased", {"sensor": sensor}), ("clean", {})):
        paths[name] = episode_path(out / name, "hole_insert", 3, "mcap")
        paths[name].parent.mkdir()
        record_episode(env, 3, paths[name], **kw)
    env.reset(3)
    return paths, sensor, env._bias.copy()  # the sim's own small per-episode offset, TCP frame


def test_calibration_recovers_the_sensor_truth(sensor_recordings):
    from irdp_data.calibrate_cli import calibrate
    from irdp_data.ft_calibration import Mount, from_tcp
    from irdp_data.ingest_config import IngestConfig

    paths, sensor, sim_bias = sensor_recordings
    ident, mount = calibrate([str(paths["tare"])], IngestConfig(no_camera=True, tcp_frame="tcp"), None, None)
    cal = ident.calibration
    assert ident.n_orientations >= 5 and ident.condition < 10
    assert mount.source == "tf ft_sensor -> tcp"
    np.testing.assert_allclose(mount.tcp_pos_m, [0, 0, 0.06], atol=1e-9)
    # the truth: the flags' bias plus the sim's own offset seen from the sensor
    true_bias = np.asarray(sensor.calibration.bias) + from_tcp(sim_bias[None], Mount(mount.tcp_pos_m))[0]
    assert cal.tool_mass_kg == pytest.approx(0.35, abs=0.005)
    np.testing.assert_allclose(cal.tool_com_m, [0.003, -0.004, 0.03], atol=0.0015)
    np.testing.assert_allclose(cal.bias[:3], true_bias[:3], atol=0.03)
    np.testing.assert_allclose(cal.bias[3:], true_bias[3:], atol=0.002)


def test_ingest_with_the_calibration_gives_back_the_clean_wrench(sensor_recordings, tmp_path):
    from irdp_data.calibrate_cli import calibrate
    from irdp_data.ingest import ingest_file
    from irdp_data.ingest_config import IngestConfig
    from irdp_data.store import DatasetWriter, open_dataset

    paths, _, sim_bias = sensor_recordings
    cal = calibrate([str(paths["tare"])], IngestConfig(no_camera=True, tcp_frame="tcp"), None, None)[0].calibration
    runs = {
        "clean": IngestConfig(),
        "raw": IngestConfig(),
        "biased": IngestConfig(ft_calibration=cal, tcp_frame="tcp"),
    }
    got, info = {}, {}
    for name, cfg in runs.items():
        with DatasetWriter(tmp_path / f"{name}.zarr") as w:
            ingest_file(paths["clean" if name == "clean" else "biased"], w, cfg, progress=False)
        got[name] = open_dataset(tmp_path / f"{name}.zarr").episode(0)
        info[name] = open_dataset(tmp_path / f"{name}.zarr").episode_info(0)
    assert info["biased"]["wrench"]["sensor_to_tcp"]["source"] == "tf ft_sensor -> tcp"
    assert any("'ft_sensor'" in w and "--tcp-frame" in w for w in info["raw"]["warnings"])  # PoseStamped: TCP unnamed
    assert not info["clean"]["warnings"]
    # the tare took the sim's own offset into the bias: the corrected wrench lacks it
    want = got["clean"]["wrench_tcp"] - sim_bias
    err = got["biased"]["wrench_tcp"] - want
    assert np.abs(err[:, :3]).max() < 0.05  # N (docs/sensor.md: the documented tolerance)
    assert np.abs(err[:, 3:]).max() < 0.003  # N m
    assert np.abs(got["raw"]["wrench_tcp"] - want)[:, :3].max() > 2.0  # uncorrected: the weight and bias


def test_calibrate_ft_command_writes_the_file_and_refuses_a_moving_recording(sensor_recordings, tmp_path, capsys):
    from irdp_data.cli import main
    from irdp_data.ft_file import read_ft_file

    paths, _, _ = sensor_recordings
    out = tmp_path / "ft.yaml"
    assert main(["calibrate-ft", str(paths["tare"]), "--tcp-frame", "tcp", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "at 6 orientation(s)" in said and "condition" in said and "residual" in said
    data = read_ft_file(out)
    assert data["ft_calibration"]["tool_mass_kg"] == pytest.approx(0.35, abs=0.005)
    assert data["sensor_offset"] == pytest.approx((0, 0, 0.06, 0, 0, 0, 1))
    # this demonstration never stands still: nothing to calibrate from, one line, no file
    assert main(["calibrate-ft", str(paths["biased"]), "--out", str(tmp_path / "no.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no still stretch" in err
    assert not (tmp_path / "no.yaml").exists()
