"""irdp-eval through a simulated wrist sensor (real MuJoCo): the reading, corrected by the ingest's
Correction, gives the policy what the clean sensor would; uncorrected, it is off by the bias."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipelines.evaluate import EvalConfig, ObservationAdapter, evaluate, main
from pipelines.evaluation.sensor import deploy
from pipelines.sim.env import make_env

BIAS = (2.0, -1.2, 1.6, 0.05, -0.04, 0.03)
SENSOR = {"sensor_bias": ",".join(map(str, BIAS)), "tool_mass": 0.4, "sensor_com": "0.02,-0.015,0.035"}
OFFSET = "0.01,0,0.07,0,0,0.3826834,0.9238795"  # the TCP 7 cm below the sensor, turned 45 deg about z
STEPS = 40  # 4 s of box_flip: the approach and the first contact (from step 29 on, seed 3)


def _write_truth(path: Path) -> Path:
    """A calibration file with the sensor's true parameters (calibrate-ft's format)."""
    path.write_text(
        "ft_calibration: {bias: [2.0, -1.2, 1.6, 0.05, -0.04, 0.03], tool_mass_kg: 0.4, "
        "tool_com_m: [0.02, -0.015, 0.035]}\nsensor_offset: [0.01, 0, 0.07, 0, 0, 0.3826834, 0.9238795]\n"
    )
    return path


def _rows(env, adapter: ObservationAdapter, actions: list | None) -> tuple[np.ndarray, list, np.ndarray]:
    """The policy's wrench rows of seed 3 driven by the teacher (or by the given actions), the
    actions, and the rows' TCP-frame wrench."""
    obs = env.reset(3)
    teacher = env.task.make_teacher(env)
    rows, done, w_tcp = [], [], []
    for k in range(STEPS):
        rows.append(adapter.row(obs, use_images=False).wrench)
        w_tcp.append(adapter.last_wrench_tcp)
        act = teacher.act(obs) if actions is None else actions[k]
        done.append(act)
        obs = env.step(*act).obs
    return np.stack(rows), done, np.stack(w_tcp)


@pytest.mark.parametrize(("wrench_key", "wrench_mean_s"), [("wrench_tcp", 0.0), ("wrench_world", 0.02)])
def test_biased_sensor_with_its_exact_calibration_gives_the_clean_rows(
    tmp_path: Path, wrench_key: str, wrench_mean_s: float
) -> None:
    env = make_env("box_flip", seed=3, image_size=(16, 16), render=False)
    clean, actions, clean_tcp = _rows(env, ObservationAdapter(wrench_key, None, 0, wrench_mean_s), None)
    cfg = EvalConfig(**SENSOR, sensor_offset=OFFSET, ft_calibration=str(_write_truth(tmp_path / "ft.yaml")))
    adapter = ObservationAdapter(wrench_key, None, 0, wrench_mean_s)
    sensed, dep = deploy(env, cfg, adapter, wrench_mean_s)
    seen, _, seen_tcp = _rows(sensed, adapter, actions)
    assert np.abs(clean[:, :3]).max() > 1.0  # the contact was reached
    np.testing.assert_allclose(seen, clean, atol=1e-9)
    raw = np.stack(sensed.clean_wrench)  # the sensor's own record of the clean rows: equal too
    assert dep is not None and len(raw) == STEPS + 1
    np.testing.assert_allclose(raw[:STEPS], clean_tcp, atol=1e-12)
    log = sensed.offset_log(seen_tcp)
    assert log["force_offset_max_n"] < 1e-9 and log["torque_offset_max_nm"] < 1e-9


def test_biased_sensor_without_calibration_is_off_by_the_bias(tmp_path: Path) -> None:
    env = make_env("box_flip", seed=3, image_size=(16, 16), render=False)
    clean, actions, _ = _rows(env, ObservationAdapter("wrench_tcp", None, 0, 0.0), None)
    adapter = ObservationAdapter("wrench_tcp", None, 0, 0.0)
    cfg = EvalConfig(sensor_bias=SENSOR["sensor_bias"], sensor_offset="0,0,0")  # at the TCP, no tool
    sensed, _ = deploy(env, cfg, adapter, 0.0)
    seen, _, _ = _rows(sensed, adapter, actions)
    np.testing.assert_allclose(seen - clean, np.broadcast_to(BIAS, clean.shape), atol=1e-9)
    log = sensed.offset_log(seen)
    np.testing.assert_allclose(log["force_offset_median_n"], BIAS[:3], atol=1e-4)
    np.testing.assert_allclose(log["torque_offset_median_nm"], BIAS[3:], atol=1e-5)


def test_results_record_the_sensor_and_its_correction(tmp_path: Path, tiny_checkpoint: Path) -> None:
    ft = _write_truth(tmp_path / "ft.yaml")
    base = {"task": "box_flip", "trials": 1, "seed_base": 500, "camera_size": (32, 32), "max_seconds": 0.3}
    cfg = EvalConfig(**base, plots=False, **SENSOR, sensor_offset=OFFSET, ft_calibration=str(ft))
    evaluate(tiny_checkpoint, cfg, tmp_path / "e", progress=False)
    res = json.loads((tmp_path / "e" / "results.json").read_text())
    assert res["sensor"]["sensor"]["bias"] == list(BIAS) and res["sensor"]["ft_calibration_file"] == str(ft)
    assert res["sensor"]["correction"]["ft_calibration"]["tool_mass_kg"] == 0.4
    assert res["trials"][0]["sensor"]["force_offset_max_n"] < 1e-6
    assert "biased wrist sensor (corrected by ft.yaml)" in (tmp_path / "e" / "results.md").read_text()
    evaluate(tiny_checkpoint, EvalConfig(**base, plots=False), tmp_path / "plain", progress=False)
    plain = json.loads((tmp_path / "plain" / "results.json").read_text())
    assert plain["sensor"] is None and "sensor" not in plain["trials"][0]


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--sensor-bias", "1,2"], "--sensor-bias: expected 6 numbers, got '1,2'"),
        (["--tool-mass", "0.4", "--ft-calibration", "{missing}"], "missing.yaml"),
        (["--tool-mass", "0.4", "--ft-calibration", "{empty}"], "expected an `ft_calibration:` mapping"),
        (["--ft-calibration", "{empty}"], "--ft-calibration, --tcp-frame: expected a simulated sensor"),
        (["--tool-mass", "0.4", "--tcp-frame", "flange"], "--tcp-frame: expected the sim's TCP frame 'tcp'"),
    ],
)
def test_bad_sensor_flags_and_files_get_one_line(tmp_path: Path, capsys, flags: list[str], message: str) -> None:
    (tmp_path / "empty.yaml").write_text("bias: [0, 0, 0, 0, 0, 0]\n")
    paths = {"missing": str(tmp_path / "missing.yaml"), "empty": str(tmp_path / "empty.yaml")}
    flags = [f.format(**paths) for f in flags]
    rc = main(["--checkpoint", str(tmp_path), "--task", "box_flip", "--out", str(tmp_path / "e"), *flags])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "e").exists()
