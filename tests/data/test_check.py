"""irdp-data check: a clean sim dataset passes; a dead, saturated or biased wrench, the same demo
under two file hashes, a squashed image and an unreadable input are flagged with their exit codes."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from irdp_data import quality
from irdp_data.cli import main
from irdp_data.compliance import StiffnessParams

os.environ.setdefault("MUJOCO_GL", "egl")
SEC = 1_000_000_000


@pytest.fixture(scope="module")
def sim_recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Seed 3 of hole_insert recorded as MCAP and as a ROS 1 bag (one demonstration, two files)."""
    from pipelines.sim.env import make_env
    from pipelines.sim.record import record_episode

    tmp = tmp_path_factory.mktemp("check")
    env = make_env("hole_insert", seed=0, image_size=(48, 48), camera_rate_hz=30)
    return {
        fmt: record_episode(env, 3, tmp / f"ep3.{ext}", fmt=fmt).path
        for fmt, ext in (("mcap", "mcap"), ("ros1", "bag"))
    }


def _check(capsys, *argv: str) -> tuple[int, dict]:
    capsys.readouterr()
    code = main(["check", *argv, "--json"])
    return code, json.loads(capsys.readouterr().out)


def test_a_clean_sim_dataset_passes(tmp_path: Path, sim_recordings, capsys) -> None:
    ds = tmp_path / "clean.zarr"
    assert main(["ingest", str(sim_recordings["mcap"]), "--out", str(ds), "--no-progress"]) == 0
    code, report = _check(capsys, str(ds))
    assert code == 0 and report["fail"] == 0, report
    assert report["inputs"][0]["kind"] == "dataset" and report["inputs"][0]["episodes"] == 1


def test_the_same_demonstration_in_two_formats_is_a_duplicate(tmp_path: Path, sim_recordings, capsys) -> None:
    code, report = _check(capsys, str(sim_recordings["mcap"]), str(sim_recordings["ros1"]))
    assert code == 1
    dup = [f for f in report["inputs"][0]["findings"] if f["check"] == "duplicate"]
    assert len(dup) == 1 and dup[0]["episode"] == 1 and dup[0]["source"].endswith("ep3.bag")


def test_a_squashed_image_is_a_warning_not_a_failure(tmp_path: Path, sim_recordings, capsys) -> None:
    ds = tmp_path / "squashed.zarr"
    argv = ["ingest", str(sim_recordings["mcap"]), "--out", str(ds), "--image-size", "48x24", "--no-progress"]
    assert main(argv) == 0
    code, report = _check(capsys, str(ds))
    assert code == 0 and [f["check"] for f in report["inputs"][0]["findings"]] == ["aspect"]
    assert main(["check", str(ds), "--strict"]) == 1


def test_the_all_zero_wrench_of_a_real_bag_fails(real_recordings: Path, capsys) -> None:
    code, report = _check(capsys, str(real_recordings / "dlo_fr3_calib_0108.bag"))
    assert code == 1
    assert (
        "the wrench is all zero" in [f for f in report["inputs"][0]["findings"] if f["level"] == "fail"][0]["message"]
    )


def test_an_unreadable_input_exits_2(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "garbage.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + os.urandom(200))
    assert main(["check", str(bad)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_a_constant_channel_and_an_all_zero_wrench_are_dead() -> None:
    t = np.linspace(0.0, 1.0, 50)
    w = np.stack([np.sin(7 * t)] * 6, axis=1)
    assert quality.dead_channels(w) == []
    w[:, 2] = -3.5
    (finding,) = quality.dead_channels(w, episode=4)
    assert finding.level == "fail" and "Fz=-3.5" in finding.message and finding.episode == 4
    assert "all zero" in quality.dead_channels(np.zeros((50, 6)))[0].message


def test_a_clipped_channel_is_saturated_and_a_peak_is_not() -> None:
    t_ns = np.arange(1000) * SEC // 1000  # 1 kHz
    fz = 30.0 * np.sin(np.linspace(0, np.pi, 1000))
    w = np.zeros((1000, 6))
    w[:, 2], w[:, 0] = fz, 0.1 * np.cos(np.arange(1000))
    assert quality.saturation(t_ns, w) == []  # one sample at the peak
    w[:, 2] = np.minimum(fz, 25.0)  # clipped at 25 N for ~0.37 s
    (finding,) = quality.saturation(t_ns, w)
    assert finding.check == "saturation" and "Fz held at its extreme 25" in finding.message


def test_a_force_that_never_falls_to_zero_fails_and_a_still_press_is_a_warning() -> None:
    t_ns = np.arange(400) * SEC // 100  # 4 s at 100 Hz: moving through free space for 2 s, then still
    pos = np.tile([0.4, 0.0, 0.3], (400, 1))
    pos[:200, 0] += np.linspace(-0.1, 0.0, 200)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (400, 1))
    wrench = np.zeros((400, 6))
    assert quality.rest_force_finding(t_ns, pos, quat, wrench + 0.2, StiffnessParams()) == []
    wrench[200:, 2] = 7.0  # standing still while pressing 7 N: the free-space rows read zero
    (press,) = quality.rest_force_finding(t_ns, pos, quat, wrench, StiffnessParams())
    assert press.level == "warn" and "force at rest 7.00 N" in press.message
    wrench[:, 2] += 4.9  # a biased sensor: the force never falls to zero
    (bias,) = quality.rest_force_finding(t_ns, pos, quat, wrench, StiffnessParams())
    assert bias.level == "fail" and "never falls below 4.90 N" in bias.message and "mm off" in bias.message


def test_the_same_demonstration_from_an_uncompensated_sensor_fails(tmp_path: Path, capsys) -> None:
    from pipelines.sim.cli import main as sim

    bias = ["--sensor-bias", "2.0,-1.2,1.6,0.05,-0.04,0.03", "--tool-mass", "0.4", "--sensor-offset", "0.01,0,0.07"]
    argv = ["record", "--task", "hole_insert", "--episodes", "1", "--seed", "3", "--image-size", "32x32"]
    assert sim([*argv, *bias, "--out", str(tmp_path / "rec")]) == 0
    code, report = _check(capsys, *map(str, sorted((tmp_path / "rec").glob("*.mcap"))))
    assert code == 1
    assert [f["check"] for f in report["inputs"][0]["findings"] if f["level"] == "fail"] == ["force_at_rest"]
