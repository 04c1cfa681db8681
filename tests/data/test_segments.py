"""--split-on-gap, --split-topic and --trim-static: one recording -> several (trimmed) episodes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from recording_factory import T0_NS, Truth

from irdp_data.cli import main
from irdp_data.ingest.segments import split_on_edges, split_on_gaps, static_trim
from irdp_data.store import open_dataset
from irdp_data.writers import RecordingWriter

SEC = 1_000_000_000


def _write(
    path: Path, spans_s: list[tuple[float, float]], still_s: float = 0.0, button: bool = False, fmt: str = "mcap"
) -> None:
    """Pose (100 Hz) and wrench (200 Hz) during each span [a, b) s, nothing between; the first and
    last `still_s` of each span hold the TCP still with no force. With `button`, a Bool topic is
    True during each span (published at 20 Hz through the whole recording)."""
    with RecordingWriter(path, fmt) as w:
        events = []
        for a, b in spans_s:
            for rate, kind in ((100.0, "pose"), (200.0, "wrench")):
                for t in np.arange(a, b, 1.0 / rate):
                    events.append((t, kind))
        end = max(b for _, b in spans_s)
        if button:
            for t in np.arange(0.0, end + 0.5, 0.05):
                events.append((t, "button"))
        for t, kind in sorted(events):
            stamp = T0_NS + round(t * SEC)
            span = next(((a, b) for a, b in spans_s if a <= t < b), None)
            if kind == "button":
                w.write_raw(
                    "/record_button", "std_msgs/msg/Bool", stamp, w.msg_class("std_msgs/msg/Bool")(span is not None)
                )
                continue
            a, b = span
            u = np.clip(t, a + still_s, b - still_s) - a  # still at both ends
            moving = a + still_s < t < b - still_s
            ts = np.array([u])
            if kind == "pose":
                w.write_pose("/tcp_pose", stamp, stamp + 2_000_000, Truth.pos(ts)[0], Truth.quat(ts)[0])
            else:
                wr = Truth.wrench_tcp(ts)[0] if moving else np.zeros(6)
                w.write_wrench("/ft_sensor/wrench", stamp, stamp + 1_000_000, wr)


def test_pure_cuts() -> None:
    t = np.array([0, 1, 2, 10, 11, 30]) * SEC
    assert split_on_gaps(t, 5.0) == [(0, 2 * SEC), (10 * SEC, 11 * SEC), (30 * SEC, 30 * SEC)]
    on = np.array([0, 1, 1, 0, 0, 1], bool)
    assert split_on_edges(t, on, 40 * SEC) == [(1 * SEC, 10 * SEC), (30 * SEC, 40 * SEC)]
    ts = np.arange(10) / 10.0
    pos = np.zeros((10, 3))
    pos[4:7, 0] = [0.01, 0.02, 0.03]  # moves from row 3 to row 6: rows 3..6 active, one row margin
    pos[7:, 0] = 0.03
    assert static_trim(ts, pos, np.zeros((10, 3)), 0.01, 1.0) == slice(2, 8)
    assert static_trim(ts, np.zeros((10, 3)), np.zeros((10, 3)), 0.01, 1.0) == slice(0, 10)  # all still: kept


def test_split_on_gap_and_reingest(tmp_path: Path, capsys) -> None:
    rec = tmp_path / "three.mcap"
    _write(rec, [(0.0, 1.5), (4.0, 5.5), (8.0, 10.0)])
    out = tmp_path / "ds.zarr"
    args = [
        "ingest",
        str(rec),
        "--out",
        str(out),
        "--no-camera",
        "--no-progress",
        "--split-on-gap",
        "1.0",
        "--task",
        "wipe",
    ]
    assert main(args) == 0
    ds = open_dataset(out)
    assert ds.n_episodes == 3
    eps = ds.attrs["episodes"]
    assert [e["segment"]["index"] for e in eps] == [0, 1, 2] and {e["source"] for e in eps} == {str(rec.resolve())}
    starts = [e["time_range_s"][0] - T0_NS / SEC for e in eps]
    ends = [e["time_range_s"][1] - T0_NS / SEC for e in eps]
    np.testing.assert_allclose(starts, [0.0, 4.0, 8.0], atol=0.11)
    np.testing.assert_allclose(ends, [1.5, 5.5, 10.0], atol=0.11)
    for i in range(3):  # no row inside a gap
        t = ds.episode(i, ["timestamp"])["timestamp"] - T0_NS / SEC
        assert np.all(np.diff(t) < 0.11)
    assert all(e["task"] == "wipe" for e in eps)
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    assert "segment 3/3 (gap 1 s in /tcp_pose)" in capsys.readouterr().out
    assert main(args) == 0  # idempotent
    assert "0 ingested (0 steps), 3 skipped" in capsys.readouterr().out
    assert open_dataset(out).n_episodes == 3
    # without splitting, the gap is refused as before
    assert main(["ingest", str(rec), "--out", str(tmp_path / "x.zarr"), "--no-camera", "--no-progress"]) == 2


def test_a_segmented_recording_is_hashed_once(tmp_path: Path, monkeypatch) -> None:
    from irdp_data.ingest import digest

    rec = tmp_path / "three.mcap"
    _write(rec, [(0.0, 1.5), (4.0, 5.5), (8.0, 10.0)])
    started: list[Path] = []
    real = digest._start
    monkeypatch.setattr(digest, "_start", lambda p: started.append(p) or real(p))
    out = tmp_path / "ds.zarr"
    assert main(["ingest", str(rec), "--out", str(out), "--no-camera", "--no-progress", "--split-on-gap", "1.0"]) == 0
    assert started == [rec]  # not once more for each of the 3 segments' episodes
    assert {e["sha256"] for e in open_dataset(out).attrs["episodes"]} == {digest.source_digest(rec)[0]}
    assert digest._prefetched == {} and digest._shared == set()


def test_split_topic_and_trim(tmp_path: Path) -> None:
    rec = tmp_path / "button.bag"
    _write(rec, [(0.5, 3.0), (4.0, 6.5)], still_s=0.8, button=True, fmt="ros1")
    out = tmp_path / "ds.zarr"
    assert (
        main(
            [
                "ingest",
                str(rec),
                "--out",
                str(out),
                "--no-camera",
                "--no-progress",
                "--split-topic",
                "/record_button",
                "--trim-static",
            ]
        )
        == 0
    )
    ds = open_dataset(out)
    assert ds.n_episodes == 2
    for i, (a, b) in enumerate([(0.5, 3.0), (4.0, 6.5)]):
        e = ds.attrs["episodes"][i]
        t0, t1 = (np.array(e["time_range_s"]) - T0_NS / SEC).tolist()
        # the still 0.8 s at each end are gone, up to a row of margin
        assert a + 0.6 <= t0 <= a + 0.85 and b - 0.95 <= t1 <= b - 0.6, (t0, t1)
        assert e["trimmed_rows"][0] >= 6 and e["trimmed_rows"][1] >= 5
        assert e["segment"]["by"] == "topic /record_button"


def test_segment_flags_refused_with_jobs(tmp_path: Path, capsys) -> None:
    assert (
        main(["ingest", str(tmp_path / "a.mcap"), "--out", str(tmp_path / "d.zarr"), "-j", "2", "--trim-static"]) == 2
    )
    assert "expected 1 with --split-on-gap" in capsys.readouterr().err


@pytest.mark.parametrize("bad", [["--split-on-gap", "0"], ["--split-on-gap", "1", "--split-topic", "/b"]])
def test_segment_config_errors(tmp_path: Path, bad: list[str], capsys) -> None:
    assert main(["ingest", str(tmp_path / "a.mcap"), "--out", str(tmp_path / "d.zarr"), *bad]) == 2
