"""--keep-raw-wrench: the wrench at its recorded rate beside the grid, kept through every operation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from recording_factory import T0_NS, Truth, write_recording

from irdp_data.cli import main
from irdp_data.raw_wrench import episode_raw_wrench
from irdp_data.store import open_dataset

SEC = 1_000_000_000


def _check_raw(ds, i: int, wrench_hz: float = 500.0) -> tuple[np.ndarray, np.ndarray]:
    t, w = episode_raw_wrench(ds, i)
    stamps = ds.episode(i, ["timestamp"])["timestamp"]
    assert t[0] > stamps[0] - 0.1 and t[-1] <= stamps[-1] and t[-1] > stamps[-1] - 1.5 / wrench_hz
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(np.diff(t), 1.0 / wrench_hz, atol=2e-6)  # every sample, at its rate
    truth = Truth.wrench_tcp(t - T0_NS / SEC)
    np.testing.assert_allclose(w, truth, atol=2e-5)
    return t, w


def test_raw_wrench_ingest_and_operations(tmp_path: Path, capsys) -> None:
    recs = []
    for i in range(3):
        recs.append(tmp_path / f"r{i}.mcap")
        write_recording(recs[-1], duration_s=1.2 + 0.3 * i, camera=None)
    out = tmp_path / "ds.zarr"
    assert (
        main(["ingest", *map(str, recs[:2]), "--out", str(out), "--no-camera", "--no-progress", "--keep-raw-wrench"])
        == 0
    )
    # a worker-process ingest (-j) copies the raw samples along with its episode
    assert (
        main(
            ["ingest", str(recs[2]), "--out", str(out), "--no-camera", "--no-progress", "--keep-raw-wrench", "-j", "2"]
        )
        == 0
    )
    ds = open_dataset(out)
    raws = [_check_raw(ds, i) for i in range(3)]
    assert ds.attrs["episodes"][0]["raw_wrench"]["rate_hz"] == 500.0
    assert ds.attrs["episodes"][1]["raw_wrench"]["start"] == ds.attrs["episodes"][0]["raw_wrench"]["stop"]
    # the operations rebuild datasets with copy_episode: the raw samples follow their episodes
    assert main(["remove", str(out), "--episodes", "0", "--yes"]) == 0
    assert main(["recompute", str(out), "--k-min", "100"]) == 0
    ds = open_dataset(out)
    for new, old in ((0, 1), (1, 2)):
        t, w = episode_raw_wrench(ds, new)
        np.testing.assert_array_equal(t, raws[old][0])
        np.testing.assert_array_equal(w, raws[old][1])
    f = tmp_path / "f.zarr"
    assert main(["filter", str(out), "--out", str(f), "--episodes", "1"]) == 0
    np.testing.assert_array_equal(episode_raw_wrench(open_dataset(f), 0)[0], raws[2][0])


def test_raw_wrench_of_a_trimmed_segment(tmp_path: Path) -> None:
    rec = tmp_path / "r.mcap"
    write_recording(rec, duration_s=2.0, camera=None)
    out = tmp_path / "ds.zarr"
    # the factory's TCP never stops; the force exceeds 4 N only for t in (0.26, 1.31) s
    assert (
        main(
            [
                "ingest",
                str(rec),
                "--out",
                str(out),
                "--no-camera",
                "--no-progress",
                "--keep-raw-wrench",
                "--trim-static",
                "--trim-speed",
                "1.0",
                "--trim-force",
                "4.0",
            ]
        )
        == 0
    )
    ds = open_dataset(out)
    start, end = ds.attrs["episodes"][0]["trimmed_rows"]
    assert start >= 1 and end >= 5, (start, end)
    t, _ = _check_raw(ds, 0)  # only the kept rows' samples
    assert t[0] - T0_NS / SEC > 0.1 and t[-1] - T0_NS / SEC < 1.5


def test_failed_ingest_leaves_no_raw_rows_visible(tmp_path: Path) -> None:
    good, bad = tmp_path / "good.mcap", tmp_path / "bad.mcap"
    write_recording(good, duration_s=1.0, camera=None)
    write_recording(bad, duration_s=1.5, camera=None, nan_wrench_at_s=1.2)
    out = tmp_path / "ds.zarr"
    args = ["--out", str(out), "--no-camera", "--no-progress", "--keep-raw-wrench"]
    assert main(["ingest", str(good), *args]) == 0
    assert main(["ingest", str(bad), *args]) == 2
    other = tmp_path / "other.mcap"
    write_recording(other, duration_s=1.3, camera=None)
    assert main(["ingest", str(other), *args]) == 0
    ds = open_dataset(out)
    assert ds.n_episodes == 2
    _check_raw(ds, 0)
    _check_raw(ds, 1)  # the refused episode left nothing that shifts the next one


def test_raw_wrench_is_the_same_with_and_without_the_bulk_path(tmp_path: Path, monkeypatch) -> None:
    rec = tmp_path / "r.mcap"
    write_recording(rec, duration_s=1.0, camera=None)
    raw = []
    for bulk in ("1", "0"):
        monkeypatch.setenv("IRDP_BULK_PARSE", bulk)
        out = tmp_path / f"ds{bulk}.zarr"
        assert main(["ingest", str(rec), "--out", str(out), "--no-camera", "--no-progress", "--keep-raw-wrench"]) == 0
        raw.append(_check_raw(open_dataset(out), 0))
    np.testing.assert_array_equal(raw[0][0], raw[1][0])
    np.testing.assert_array_equal(raw[0][1], raw[1][1])
