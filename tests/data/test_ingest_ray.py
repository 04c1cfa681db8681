"""`irdp-data ingest --ray`: files staged as Ray tasks, committed by the driver in input order.

The driver-side ordering and commit (`commit_in_order`) is checked with a process pool, without
Ray; the Ray path itself on a local 2-CPU cluster (skipped where ray is not installed: it is the
optional `cluster` extra, not part of `test`).
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from recording_factory import write_recording

from irdp_data.cli_runner import run_cli
from irdp_data.errors import IrdpError
from irdp_data.ingest.batch import _Tally, batch_config
from irdp_data.ingest.ray_batch import commit_in_order
from irdp_data.ingest.stages import stage_worker
from irdp_data.ingest_config import IngestConfig
from irdp_data.store import open_dataset


def cli(*argv: str) -> int:
    return run_cli("irdp-data", "test", {"ingest": "irdp_data.ingest"}, [*map(str, argv), "--no-progress"])


def assert_same_dataset(a_path: Path, b_path: Path) -> None:
    """Array for array, and episode for episode (all provenance but the ingest wall-clock time)."""
    a, b = open_dataset(a_path), open_dataset(b_path)
    assert a.keys == b.keys and a.episode_ends.tolist() == b.episode_ends.tolist()
    for key in a.keys:
        np.testing.assert_array_equal(
            np.asarray(a.arrays[key][: a.n_steps]), np.asarray(b.arrays[key][: b.n_steps]), err_msg=key
        )
    strip = [{k: v for k, v in ep.items() if k != "ingested_utc"} for ep in a.attrs["episodes"]]
    assert strip == [{k: v for k, v in ep.items() if k != "ingested_utc"} for ep in b.attrs["episodes"]]
    assert {k: v for k, v in a.attrs.items() if k != "episodes"} == {
        k: v for k, v in b.attrs.items() if k != "episodes"
    }


def no_stages(folder: Path) -> bool:
    return not [q for q in folder.iterdir() if ".stage-" in q.name]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> list[Path]:
    """Input order on purpose: the longest first (it finishes last), a duplicate, a bad file."""
    d = tmp_path_factory.mktemp("recs")
    recs = []
    for i, (fmt, dur) in enumerate((("mcap", 3.0), ("ros1", 1.0), ("mcap", 1.3))):
        recs.append(d / f"r{i}.{'bag' if fmt == 'ros1' else 'mcap'}")
        write_recording(recs[-1], fmt, duration_s=dur)
    (d / "bad.mcap").write_text("junk")
    return [recs[0], recs[1], d / "bad.mcap", recs[2], recs[1]]


@pytest.fixture(scope="module")
def serial(recordings, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("serial") / "serial.zarr"
    assert cli("ingest", *recordings, "--out", out, "--skip-bad") == 1  # the bad file
    assert open_dataset(out).n_episodes == 3
    return out


def _ordered_commit(paths: list[Path], out: Path, cfg: IngestConfig, window: int) -> list:
    """commit_in_order fed by a real process pool: the driver side of --ray, without Ray."""
    cfg, root = batch_config(cfg, out)
    reports: list = []
    with ProcessPoolExecutor(max_workers=2) as pool:
        commit_in_order(
            [str(p) for p in paths],
            out,
            root,
            _Tally(cfg.skip_bad, reports).add,
            submit=lambda i, p: pool.submit(stage_worker, p, str(out), cfg, i, False),
            result=lambda fut, p: fut.result(),
            window=window,
        )
    return reports


def test_ordered_commit_equals_serial_ingest(recordings, serial, tmp_path) -> None:
    out = tmp_path / "ordered.zarr"
    reports = _ordered_commit(recordings, out, IngestConfig(skip_bad=True), window=3)
    assert [r.status for r in reports] == ["ingested", "ingested", "failed", "ingested", "skipped"]
    assert [r.source for r in reports] == [str(p) for p in recordings]
    assert "junk" in reports[2].message or "bad.mcap" in reports[2].message
    assert_same_dataset(serial, out)
    assert no_stages(tmp_path)


def test_ordered_commit_stops_at_a_bad_file_and_leaves_no_stages(recordings, serial, tmp_path) -> None:
    out = tmp_path / "stop.zarr"
    with pytest.raises(IrdpError, match="bad.mcap"):
        _ordered_commit(recordings, out, IngestConfig(skip_bad=False), window=4)
    ds = open_dataset(out)  # the two files before the bad one are committed, in order
    assert ds.n_episodes == 2
    assert [e["sha256"] for e in ds.attrs["episodes"]] == [
        e["sha256"] for e in open_dataset(serial).attrs["episodes"][:2]
    ]
    assert no_stages(tmp_path)  # the files staged after the bad one were waited for and removed


def test_ray_missing_says_how_to_install(recordings, tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as where it is absent
    assert cli("ingest", recordings[1], "--out", tmp_path / "d.zarr", "--ray") == 2
    assert "pip install 'irdp[cluster]'" in capsys.readouterr().err
    assert not (tmp_path / "d.zarr").exists()


def test_ray_address_nobody_listens_on_is_a_one_line_error(recordings, tmp_path, capsys) -> None:
    pytest.importorskip("ray", reason="ray is the optional extra: pip install 'irdp[cluster]'")
    with socket.socket() as s:  # a port that was free a moment ago
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert cli("ingest", recordings[1], "--out", tmp_path / "d.zarr", "--ray", f"127.0.0.1:{port}") == 2
    assert f"--ray 127.0.0.1:{port}: no Ray cluster answers there" in capsys.readouterr().err
    assert not (tmp_path / "d.zarr").exists()


def test_ray_ingest_equals_jobs_1_on_a_two_cpu_cluster(recordings, serial, tmp_path, capsys) -> None:
    ray = pytest.importorskip("ray", reason="ray is the optional extra: pip install 'irdp[cluster]'")
    ray.init(num_cpus=2, include_dashboard=False)
    try:
        out = tmp_path / "ray.zarr"
        assert cli("ingest", *recordings, "--out", out, "--ray", "--skip-bad") == 1  # the bad file
        printed = capsys.readouterr()
        assert "ray: 2 CPUs in the cluster" in printed.err and "ray:" not in printed.out  # a note: stderr
        assert "1 skipped, 1 failed" in printed.out and "bad.mcap" in printed.err
        assert_same_dataset(serial, out)
        assert no_stages(tmp_path)
        # Again: every file already in the dataset is skipped by the workers; nothing changes.
        assert cli("ingest", *recordings[:2], "--out", out, "--ray") == 0
        assert "0 ingested (0 steps), 2 skipped" in capsys.readouterr().out
        assert_same_dataset(serial, out)
    finally:
        ray.shutdown()


@pytest.mark.slow
def test_ray_worker_killed_mid_file_loses_nothing_committed(recordings, serial, tmp_path) -> None:
    """kill -9 the worker staging the long file: the task is retried, the dataset still equals --jobs 1."""
    ray = pytest.importorskip("ray", reason="ray is the optional extra: pip install 'irdp[cluster]'")
    import psutil

    long = tmp_path / "long.mcap"
    write_recording(long, duration_s=60.0)
    ref = tmp_path / "ref.zarr"
    assert cli("ingest", recordings[1], long, "--out", ref) == 0
    ray.init(num_cpus=2, include_dashboard=False)
    killed: list[int] = []

    def kill_the_stager() -> None:  # the worker process whose stage folder has appeared
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            if any(".stage-" in q.name and q.is_dir() for q in tmp_path.iterdir()):  # mid-file
                for p in psutil.process_iter(["cmdline"]):
                    if any("_stage_in_cwd" in part for part in p.info["cmdline"] or []):
                        os.kill(p.pid, signal.SIGKILL)
                        killed.append(p.pid)
            time.sleep(0.05)

    try:
        out = tmp_path / "ray.zarr"
        assert cli("ingest", recordings[1], "--out", out) == 0
        watcher = threading.Thread(target=kill_the_stager, daemon=True)
        watcher.start()
        assert cli("ingest", recordings[1], long, "--out", out, "--ray") == 0
        watcher.join()
        assert killed
        assert_same_dataset(ref, out)
        # What the killed attempt leaves is its hidden, never-read stage (see docs/scale.md).
        left = {q.name for q in tmp_path.iterdir()} - {
            "long.mcap",
            "ray.zarr",
            "ref.zarr",
            ".ray.zarr.lock",
            ".ref.zarr.lock",
        }
        assert all(name.startswith("..ray.zarr.stage-") for name in left), left
    finally:
        ray.shutdown()
