"""irdp-probe on a real recorded-and-ingested switch_toggle episode with tiny policies."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from tiny_policies import tiny_policy

from irdp_data.ingest import ingest_files
from irdp_data.ingest_config import IngestConfig
from pipelines.probe import ProbeConfig, main, probe
from pipelines.probe_report import teacher_response
from pipelines.sim.env import make_env
from pipelines.sim.record import CAMERA_RATE_HZ, record_episode


@pytest.fixture(scope="module")
def contact_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One scripted switch press (contact over a third of its steps), ingested at the tiny policies'
    24x24 (read-only: the probe writes beside its --out only)."""
    tmp = tmp_path_factory.mktemp("contact")
    env = make_env("switch_toggle", seed=4, image_size=(24, 24), camera_rate_hz=CAMERA_RATE_HZ)
    record_episode(env, 4, tmp / "switch_toggle_00004.mcap")
    ingest_files([tmp / "switch_toggle_00004.mcap"], tmp / "d.zarr", IngestConfig(), progress=False)
    return tmp / "d.zarr"


def test_teacher_response_is_the_least_squares_slope() -> None:
    f = np.array([1.0, 2.0, 3.0, 4.0])
    assert teacher_response(f, 0.002 * f - 0.001) == pytest.approx(0.002)
    assert math.isnan(teacher_response(np.ones(3), np.zeros(3)))


def test_probe_numbers_respond_to_force_only_for_a_policy_that_reads_it(
    tmp_path: Path, contact_data: Path, tiny_checkpoint: Path, capsys
) -> None:
    rc = main(
        ["--checkpoint", str(tiny_checkpoint), "--data", str(contact_data), "--out", str(tmp_path / "p")]
        + ["--max-windows", "6", "--delta-n", "2"]
    )
    out = capsys.readouterr().out
    assert rc == 0 and "| policy: next target along n per N added [mm/N] |" in out
    r = json.loads((tmp_path / "p" / "probe.json").read_text())
    assert (tmp_path / "p" / "probe.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert r["contact_steps"] >= 6 and r["force_response_mm_per_n"]["n"] == 6 and r["f_min_n"] == 0.5
    resp = np.array(r["per_window"]["response_mm_per_n"])
    assert np.isfinite(resp).all() and np.abs(resp).max() > 1e-3  # the SSL policy's target moves with the wrench
    assert r["zeroed_wrench_shift_norm_mm"]["mean"] > 1e-3
    assert 0 < r["attention_force_share"]["contact"] < 1 and 0 < r["attention_force_share"]["free"] < 1
    comp = r["compliance_mm_per_n"]
    assert 1e3 / 10000 <= comp["p10"] <= comp["p90"] <= 1e3 / 200 and math.isfinite(r["teacher_response_mm_per_n"])
    # DP reads no wrench: nothing moves, and it has no attention to report
    dp = tmp_path / "dp"
    dp.mkdir()
    tiny_policy("dp").save(dp)
    d = probe(dp, contact_data, ProbeConfig(max_windows=6))
    assert d["per_window"]["response_mm_per_n"] == [0.0] * 6 and d["zeroed_wrench_shift_norm_mm"]["mean"] == 0.0
    assert d["attention_force_share"] == {"contact": None, "free": None}
    assert d["teacher_response_mm_per_n"] == r["teacher_response_mm_per_n"]  # from the dataset alone


def test_probe_refuses_a_dataset_without_contact(
    tmp_path: Path, contact_data: Path, tiny_checkpoint: Path, capsys
) -> None:
    rc = main(["--checkpoint", str(tiny_checkpoint), "--data", str(contact_data), "--f-min-n", "1000"])
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("error:")]  # beside the progress notes
    assert rc == 2 and len(errors) == 1 and "no contact step with |F| > 1000 N" in errors[0] and "Traceback" not in err
