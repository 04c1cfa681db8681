"""`irdp-data inspect`: rates, stamp problems and stream choices on recordings with known defects."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter

from irdp_data.cli import main
from irdp_data.images import encode_image
from irdp_data.inspect import describe, stamp_stats
from irdp_data.writers import RecordingWriter

T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def _defective(path: Path, fmt: str = "mcap") -> None:
    """1 s of wrench at 1 kHz, pose at 500 Hz, camera at 30 Hz, with known defects:

    wrench: logged 5 ms after its stamp, stamp of message 100 repeated at 101;
    pose: a 30 ms hole after 0.5 s; camera: frame 10 stamped before frame 9.
    """
    jpeg = encode_image(np.full((24, 32, 3), 90, np.uint8))
    with RecordingWriter(path, fmt, "sqlite3") as w:
        for i in range(1000):
            stamp = T0 + (100 if i == 101 else i) * MS
            w.write_wrench("/ft", stamp, T0 + i * MS + 5 * MS, [0, 0, -1, 0, 0, 0])
        for i in range(500):
            if not 250 < i < 265:
                w.write_pose("/tcp_pose", T0 + 2 * i * MS, T0 + 2 * i * MS, [0.5, 0, 0.2], [0, 0, 0, 1])
        for i in range(30):
            stamp = T0 + (8.5 if i == 10 else i) * 33 * MS
            w.write_compressed_image("/cam", int(stamp), T0 + i * 33 * MS + 40 * MS, jpeg)


def test_stamp_stats_counts_each_defect() -> None:
    stamps = np.array([0, 10, 20, 20, 30, 25, 40, 100, 110], dtype=np.int64) * MS
    s = stamp_stats(stamps, gap_factor=5.0)
    assert s["repeated"] == 1 and s["backwards"] == 1
    assert s["rate_hz"] == pytest.approx(100.0)  # median positive period 10 ms
    assert s["gaps"] == 1 and s["max_gap_s"] == pytest.approx(0.06)
    assert stamp_stats(np.array([], np.int64))["rate_hz"] is None
    assert stamp_stats(np.array([5], np.int64))["first_s"] == 5e-9


@pytest.mark.parametrize("fmt", ["mcap", "ros2", "ros1"])
def test_describe_reports_rates_and_defects(tmp_path: Path, fmt: str) -> None:
    path = tmp_path / {"mcap": "d.mcap", "ros2": "d", "ros1": "d.bag"}[fmt]
    _defective(path, fmt)
    desc = describe(path)
    topics = {t["name"]: t for t in desc["topics"]}
    assert set(topics) == {"/ft", "/tcp_pose", "/cam"}
    ft, pose, cam = topics["/ft"], topics["/tcp_pose"], topics["/cam"]
    assert (ft["count"], pose["count"], cam["count"]) == (1000, 486, 30)
    assert ft["stamps"] == "header" and ft["rate_hz"] == pytest.approx(1000.0)
    assert ft["repeated"] == 1 and ft["backwards"] == 0  # stamps 99, 100, 100, 102: a repeat, nothing backwards
    assert ft["log_minus_stamp_ms"]["median"] == pytest.approx(5.0)
    assert pose["rate_hz"] == pytest.approx(500.0) and pose["gaps"] == 1 and pose["max_gap_s"] == pytest.approx(0.030)
    assert cam["backwards"] == 1 and cam["image"] == "jpeg 32x24"
    assert desc["duration_s"] == pytest.approx(0.999 + 0.005)
    assert desc["streams"]["ingest"]["defaults"] == {
        "ok": True,
        "topics": {"camera": "/cam", "wrench": "/ft", "pose": "/tcp_pose"},
        "notes": [],
    }


def test_ambiguous_and_missing_streams_are_named(tmp_path: Path) -> None:
    path = tmp_path / "two.mcap"
    with RecordingWriter(path) as w:
        for i in range(20):
            w.write_wrench("/ft_a", T0 + i * MS, T0 + i * MS, [0] * 6)
            w.write_wrench("/ft_b", T0 + i * MS, T0 + i * MS, [0] * 6)
    desc = describe(path)
    assert desc["streams"]["candidates"] == {"camera": [], "wrench": ["/ft_a", "/ft_b"], "pose": []}
    no_cam = desc["streams"]["ingest"]["--no-camera"]
    assert not no_cam["ok"] and "--wrench-topic" in no_cam["error"] and "/ft_a, /ft_b" in no_cam["error"]
    assert not desc["streams"]["ingest"]["defaults"]["ok"]


def test_cli_table_json_and_exit_status(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = tmp_path / "d.mcap"
    _defective(good)
    assert main(["inspect", str(good)]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0] == str(good)
    row = next(line for line in lines if line.strip().startswith("/ft "))
    assert row.split() == ["/ft", "geometry_msgs/msg/WrenchStamped", "1000", "1", "1000.0", "header"]
    assert "1 repeated header stamps" in out and "1 gaps > 5x median period (longest 0.030 s)" in out
    assert "ingest (defaults): camera /cam, wrench /ft, pose /tcp_pose" in out

    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"")
    assert main(["inspect", "--json", str(good), str(bad)]) == 2
    docs = json.loads(capsys.readouterr().out)
    assert [d["path"] for d in docs] == [str(good), str(bad)]
    assert docs[1] == {"path": str(bad), "error": f"{bad}: empty file"}
    assert docs[0]["topics"][0]["name"] == "/cam"

    assert main(["inspect", "--no-stamps", str(good)]) == 0
    assert "rate Hz" in capsys.readouterr().out


def test_json_encoded_topics_get_an_unsupported_encoding_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "json.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start(profile="", library="test")
        ch = w.register_channel("/state", "json", w.register_schema("State", "jsonschema", b"{}"))
        for i in range(4):
            w.add_message(ch, log_time=T0 + i * 500 * MS, publish_time=T0, data=b'{"q": 1}')
        w.finish()
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "unsupported message encoding json on topic /state" in out
    row = next(line for line in out.splitlines() if line.strip().startswith("/state "))
    assert row.split() == ["/state", "State", "4", "1", "2.0", "log"]  # rate from log times
