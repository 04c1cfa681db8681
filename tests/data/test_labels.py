"""Episode labels (task, success, tags) from recordings' metadata and ingest flags; info --json."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from recording_factory import T0_NS, Truth

from irdp_data.cli import main
from irdp_data.errors import ConfigError
from irdp_data.labels import episode_labels, labels_from_metadata, parse_success, parse_tags
from irdp_data.store import open_dataset
from irdp_data.writers import RecordingWriter


def test_labels_from_metadata_order_and_spellings() -> None:
    meta = {
        "other": {"task": "wipe", "tags": "a, b"},
        "irdp_sim": {"task": "box_flip", "success": "false", "seed": "3"},
        "camera_info": {"fx": "500"},  # no label keys: ignored
    }
    # irdp_sim first, then other records by name override it; tags accumulate
    assert labels_from_metadata(meta) == {"task": "wipe", "success": False, "tags": ["a", "b"]}
    assert labels_from_metadata({}) == {"task": None, "success": None, "tags": []}
    assert labels_from_metadata({"r": {"success": "unknown"}})["success"] is None
    # given at ingest overrides the recording's task/success, adds tags
    got = episode_labels(meta, "box_flip", True, ["k_low", "a"])
    assert got == {"task": "box_flip", "success": True, "tags": ["a", "b", "k_low"]}
    assert parse_tags('["x", " y "]') == ["x", "y"] and parse_tags(None) == []
    assert parse_success("Yes") is True and parse_success("0") is False and parse_success("") is None
    with pytest.raises(ConfigError, match="expected true or false"):
        parse_success("maybe")


@pytest.mark.parametrize("fmt,name", [("mcap", "rec.mcap"), ("ros1", "rec.bag")])
def test_ingest_stores_labels_from_metadata_and_flags(tmp_path: Path, fmt: str, name: str, capsys) -> None:
    """A recording's metadata record (MCAP metadata / ROS 1 JSON sidecar) labels its episode;
    --task/--success/--tag override and add; info and info --json show them."""
    labelled = tmp_path / name
    plain = tmp_path / ("plain_" + name)
    _write_short(labelled, fmt, {"task": "peg_in_hole", "success": "false", "tags": "day2"})
    _write_short(plain, fmt, None, n=550)  # other bytes: a bag's sidecar is not part of its sha256
    out = tmp_path / "ds.zarr"
    assert main(["ingest", str(labelled), "--out", str(out), "--no-camera", "--no-progress"]) == 0
    assert (
        main(
            [
                "ingest",
                str(plain),
                "--out",
                str(out),
                "--no-camera",
                "--no-progress",
                "--task",
                "wipe",
                "--success",
                "true",
                "--tag",
                "k_low",
                "--tag",
                "op_anna",
            ]
        )
        == 0
    )
    eps = open_dataset(out).attrs["episodes"]
    assert (eps[0]["task"], eps[0]["success"], eps[0]["tags"]) == ("peg_in_hole", False, ["day2"])
    assert (eps[1]["task"], eps[1]["success"], eps[1]["tags"]) == ("wipe", True, ["k_low", "op_anna"])
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "tasks: peg_in_hole (1), wipe (1)" in text
    assert "task peg_in_hole  FAILED  tags day2" in text and "task wipe  success  tags k_low,op_anna" in text
    assert main(["info", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    ep = d["episodes"][0]
    for key in ("source", "sha256", "task", "success", "tags", "steps", "salvaged", "sync_report"):
        assert key in ep, key
    assert ep["source"] == str(labelled.resolve()) and len(ep["sha256"]) == 64 and ep["salvaged"] is False
    assert ep["steps"] == open_dataset(out).episode_lengths[0] and "streams" in ep["sync_report"]
    assert d["tasks"] == {"peg_in_hole": 1, "wipe": 1}


def _write_short(path: Path, fmt: str, labels: dict[str, str] | None, n: int = 500) -> None:
    """A 1 s force-only recording written with RecordingWriter, optionally with a label record."""
    with RecordingWriter(path, fmt) as w:
        for k in range(n):
            t = T0_NS + k * 2_000_000
            ts = np.array([k * 0.002])
            w.write_wrench("/ft_sensor/wrench", t, t + 1000, Truth.wrench_tcp(ts)[0], frame_id="tcp")
            if k % 5 == 0:
                w.write_pose("/tcp_pose", t, t + 2000, Truth.pos(ts)[0], Truth.quat(ts)[0])
        if labels is not None:
            w.write_metadata("episode", labels)


def test_sim_recording_labels(tmp_path: Path, capsys) -> None:
    """The sim's irdp_sim record gives task and success."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from pipelines.sim.env import make_env
    from pipelines.sim.record import record_episode

    env = make_env("switch_toggle", seed=0, image_size=(32, 32), camera_rate_hz=30)
    summary = record_episode(env, 1, tmp_path / "sw.mcap")
    out = tmp_path / "sim.zarr"
    assert main(["ingest", summary.path, "--out", str(out), "--no-progress", "--tag", "sim"]) == 0
    ep = open_dataset(out).attrs["episodes"][0]
    assert (ep["task"], ep["success"], ep["tags"]) == ("switch_toggle", summary.success, ["sim"])
