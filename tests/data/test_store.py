"""The journaled Zarr episode store: appends, rollback, crash recovery, locking, plain-zarr reads."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import zarr
from dataset_snapshot import snapshot

from irdp_data.errors import DatasetError
from irdp_data.store import CONTRACT, DatasetWriter, open_dataset


def _rows(n: int, seed: int, image: bool = True) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    rows = {
        "timestamp": 1.7e9 + np.arange(n) * 0.1 + seed,
        "tcp_pos": rng.normal(size=(n, 3)).astype(np.float32),
        "tcp_quat": rng.normal(size=(n, 4)).astype(np.float32),
        "wrench_tcp": rng.normal(size=(n, 6)).astype(np.float32),
        "wrench_world": rng.normal(size=(n, 6)).astype(np.float32),
        "stiffness": rng.uniform(200, 1e4, size=n).astype(np.float32),
        "virtual_target": rng.normal(size=(n, 3)).astype(np.float32),
    }
    if image:
        rows["camera0_rgb"] = rng.integers(0, 255, size=(n, 8, 10, 3), dtype=np.uint8)
    return rows


def _append(path: Path, rows: dict[str, np.ndarray], source: str, slab: int = 7) -> None:
    with DatasetWriter(path, root_attrs={"ingest_config": {"rate_hz": 10.0}}) as ds:
        with ds.episode({"source": source, "sha256": source * 4}, flush_rows=slab) as ep:
            n = len(rows["timestamp"])
            for i in range(0, n, 5):  # several appends and flushes per episode
                ep.append({k: v[i : i + 5] for k, v in rows.items()})


def test_append_and_read_back_follow_the_contract(tmp_path):
    path = tmp_path / "d.zarr"
    a, b = _rows(23, 1), _rows(11, 2)
    _append(path, a, "a")
    _append(path, b, "b")
    ds = open_dataset(path)
    assert ds.n_episodes == 2 and ds.episode_ends.tolist() == [23, 34]
    assert ds.episode_lengths.tolist() == [23, 11]
    for i, src in enumerate((a, b)):
        ep = ds.episode(i)
        for k, v in src.items():
            np.testing.assert_array_equal(ep[k], v.astype(CONTRACT[k][1]))
    np.testing.assert_array_equal(ds.episode(-1)["stiffness"], b["stiffness"])
    assert ds.episode_info(1)["source"] == "b" and ds.episode_info(1)["n_steps"] == 11
    assert ds.attrs["ingest_config"] == {"rate_hz": 10.0}
    for k, (_, dtype) in CONTRACT.items():
        assert ds.arrays[k].dtype == np.dtype(dtype)
    # Images are stored one frame per chunk (a training window reads exactly its frames).
    assert ds.arrays["camera0_rgb"].chunks == (1, 8, 10, 3)
    # Readable with zarr alone, diffusion_policy ReplayBuffer layout.
    g = zarr.open_group(str(path), mode="r")
    assert g["meta/episode_ends"][:].tolist() == [23, 34]
    assert g["data/tcp_pos"].shape == (34, 3)
    with DatasetWriter(path) as ds:
        assert ds.has_source("a" * 4) and not ds.has_source("c" * 4)
    with pytest.raises(DatasetError, match="out of range"):
        open_dataset(path).episode(2)


def test_a_failing_episode_leaves_the_dataset_exactly_as_before(tmp_path):
    path = tmp_path / "d.zarr"
    _append(path, _rows(13, 1), "a")
    before = snapshot(path)
    rows = _rows(40, 2)
    with DatasetWriter(path) as ds:
        with pytest.raises(RuntimeError):
            with ds.episode({"source": "b", "sha256": "b"}, flush_rows=8) as ep:
                ep.append({k: v[:30] for k, v in rows.items()})  # flushed past the committed end
                raise RuntimeError("bad input in the middle of the episode")
    assert snapshot(path) == before
    assert open_dataset(path).arrays["tcp_pos"].shape == (13, 3)  # the grown rows are gone too
    assert not (path / ".irdp_journal.json").exists()
    _append(path, _rows(5, 3), "c")  # and the next episode lands right after the first
    assert open_dataset(path).episode_ends.tolist() == [13, 18]


def test_a_failing_first_episode_leaves_nothing_behind(tmp_path):
    path = tmp_path / "new.zarr"
    with DatasetWriter(path) as ds:
        with pytest.raises(RuntimeError):
            with ds.episode({"source": "a"}) as ep:
                ep.append(_rows(100, 1))
                raise RuntimeError("boom")
    assert not path.exists()
    assert [p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock")] == []


def test_mismatched_episodes_are_refused_and_rolled_back(tmp_path):
    path = tmp_path / "d.zarr"
    _append(path, _rows(9, 1), "a")
    before = snapshot(path)
    with pytest.raises(DatasetError, match="no-camera"):
        _append(path, _rows(9, 2, image=False), "b")
    bad = _rows(9, 3)
    bad["camera0_rgb"] = np.zeros((9, 4, 4, 3), np.uint8)
    with pytest.raises(DatasetError, match="shape"):
        _append(path, bad, "c")
    with pytest.raises(DatasetError, match="unequal length"):
        with DatasetWriter(path) as ds, ds.episode({"source": "d"}) as ep:
            ep.append({"timestamp": np.zeros(3), "tcp_pos": np.zeros((2, 3))})
    with pytest.raises(DatasetError, match="no rows"):
        with DatasetWriter(path) as ds, ds.episode({"source": "e"}):
            pass
    assert snapshot(path) == before


def test_not_a_dataset_is_refused(tmp_path):
    with pytest.raises(DatasetError, match="not an irdp dataset"):
        open_dataset(tmp_path)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "file.txt").write_text("x")
    with pytest.raises(DatasetError, match="not empty"):
        with DatasetWriter(tmp_path / "junk"):
            pass
    zarr.open_group(str(tmp_path / "plain.zarr"), mode="w")
    with pytest.raises(DatasetError, match="not an irdp dataset"):
        with DatasetWriter(tmp_path / "plain.zarr"):
            pass


_WRITER_SCRIPT = textwrap.dedent(
    """
    import os, signal, sys, time
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_store import _rows
    from irdp_data.cli_runner import configure_logging
    from irdp_data.store import DatasetWriter
    configure_logging()  # as the CLI does: notes on stderr
    path, source, n, mode = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    rows = _rows(n, len(source))
    with DatasetWriter(path) as ds:
        if mode == "hold":  # the lock is held: wait for the test's go (a file beside the dataset)
            print("locked", flush=True)
            while not os.path.exists(path + ".go"):
                time.sleep(0.01)
        with ds.episode({{"source": source, "sha256": source}}, flush_rows=10) as ep:
            for i in range(n):
                ep.append({{k: v[i : i + 1] for k, v in rows.items()}})
                if mode == "die" and i == n // 2:
                    print("flushed", flush=True)
                    os.kill(os.getpid(), signal.SIGKILL)
    """
)


def _writer(tmp_path: Path, path: Path, source: str, n: int, mode: str) -> subprocess.Popen:
    script = tmp_path / "writer.py"
    script.write_text(_WRITER_SCRIPT.format(tests=str(Path(__file__).parent)))
    return subprocess.Popen(
        [sys.executable, str(script), str(path), source, str(n), mode],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_kill_9_mid_episode_is_rolled_back_by_the_next_writer(tmp_path):
    path = tmp_path / "d.zarr"
    _append(path, _rows(12, 1), "a")
    before = snapshot(path)
    proc = _writer(tmp_path, path, "killed", 60, "die")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL and "flushed" in out
    assert (path / ".irdp_journal.json").exists()  # the crash left a half-written episode
    assert snapshot(path) == before  # which readers do not see
    _append(path, _rows(4, 5), "b")  # the next writer rolls it back, then appends
    ds = open_dataset(path)
    assert ds.episode_ends.tolist() == [12, 16] and [e["source"] for e in ds.attrs["episodes"]] == ["a", "b"]
    assert not list(path.rglob("*.partial"))


def test_kill_9_during_the_first_episode_leaves_no_dataset(tmp_path):
    path = tmp_path / "new.zarr"
    proc = _writer(tmp_path, path, "killed", 60, "die")
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not path.exists()
    _append(path, _rows(4, 5), "b")  # the stale temporary folder is cleaned up
    assert open_dataset(path).episode_ends.tolist() == [4]
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".new.zarr.tmp")] == []


def test_two_concurrent_writers_are_serialised(tmp_path):
    path = tmp_path / "d.zarr"
    first = _writer(tmp_path, path, "first", 30, "hold")
    assert first.stdout.readline().strip() == "locked"
    second = _writer(tmp_path, path, "second", 30, "run")
    # the second says it waits, and does: no episode of its own until the first lets go
    assert second.stderr.readline().startswith("waiting for another writer")
    time.sleep(0.3)
    assert second.poll() is None and not (path / "zarr.json").exists()
    (tmp_path / "d.zarr.go").touch()
    procs = [first, second]
    outs = [p.communicate(timeout=120)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    ds = open_dataset(path)
    assert ds.episode_ends.tolist() == [30, 60]
    for i, ep_info in enumerate(ds.attrs["episodes"]):
        np.testing.assert_array_equal(ds.episode(i)["tcp_pos"], _rows(30, len(ep_info["source"]))["tcp_pos"])


def test_a_reader_during_a_write_sees_only_committed_episodes(tmp_path):
    path = tmp_path / "d.zarr"
    _append(path, _rows(6, 1), "a")
    with DatasetWriter(path) as ds, ds.episode({"source": "b"}, flush_rows=4) as ep:
        ep.append(_rows(20, 2))
        time.sleep(0.01)
        seen = open_dataset(path)
        assert seen.n_episodes == 1 and seen.n_steps == 6
        np.testing.assert_array_equal(seen.episode(0)["tcp_pos"], _rows(6, 1)["tcp_pos"])
    assert open_dataset(path).n_episodes == 2


def test_a_new_dataset_failing_before_any_row_is_written_leaves_nothing_behind(tmp_path):
    path = tmp_path / "new.zarr"
    with DatasetWriter(path) as ds:
        with pytest.raises(RuntimeError):
            with ds.episode({"source": "a"}) as ep:
                ep.append(_rows(3, 1))  # under flush_rows: still buffered
                raise RuntimeError("boom")
        assert ds.attrs["n_episodes"] == 0 and ds.attrs["episodes"] == []
        _append_into(ds, _rows(9, 2), "b")  # the same writer goes on with the next episode
    assert open_dataset(path).episode_ends.tolist() == [9]
    assert [p.name for p in tmp_path.iterdir() if not p.name.endswith(".lock")] == ["new.zarr"]


def _append_into(ds: DatasetWriter, rows: dict[str, np.ndarray], source: str) -> None:
    with ds.episode({"source": source, "sha256": source * 4}, flush_rows=4) as ep:
        ep.append(rows)
