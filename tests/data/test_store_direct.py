"""A new dataset's first episode is written without zarr (store._Held, zarr_files.py): the same
files, byte for byte, as zarr writes for the same rows (that a one-file ingest does not load
zarr at all: tests/data/test_ingest_speed.py); rows held before zarr is asked for (the raw-rate wrench, another episode) are handed
over whole; a failing first episode leaves nothing behind, frame files included."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from irdp_data.errors import DatasetError
from irdp_data.store import DatasetWriter, _frames_writable, open_dataset


def _rows(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "timestamp": 1.7e9 + np.arange(n) * 0.1 + seed,
        "tcp_pos": rng.normal(size=(n, 3)).astype(np.float32),
        "stiffness": rng.uniform(200, 1e4, size=n),  # float64 in: stored as the contract's float32
        "camera0_rgb": rng.integers(0, 255, size=(n, 6, 8, 3), dtype=np.uint8),
    }


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _write(path: Path, rows: dict[str, np.ndarray], through_zarr_at: int | None) -> None:
    """One episode in slabs of 700 rows; `through_zarr_at`: the row at which the writer's zarr
    group is asked for (None: never)."""
    with DatasetWriter(path, root_attrs={"ingest_config": {"rate_hz": 10.0}}) as ds:
        with ds.episode({"source": "a", "sha256": "ab" * 32}, flush_rows=64) as ep:
            for i in range(0, len(rows["timestamp"]), 700):
                if through_zarr_at is not None and i >= through_zarr_at:
                    assert ds.group is not None
                ep.append({k: v[i : i + 700] for k, v in rows.items()})


@pytest.mark.parametrize("held_until", [0, 2100])  # all rows through zarr; some held, then handed over
def test_the_files_are_those_zarr_writes(tmp_path: Path, held_until: int) -> None:
    rows = _rows(5000, 1)  # 5000 rows: two lowdim chunks of 4096, the second padded
    _write(tmp_path / "direct.zarr", rows, None)
    _write(tmp_path / "zarr.zarr", rows, held_until)
    direct, reference = _files(tmp_path / "direct.zarr"), _files(tmp_path / "zarr.zarr")
    assert direct.keys() == reference.keys() and "data/tcp_pos/c.1.0" in direct
    assert [name for name in direct if direct[name] != reference[name]] == []
    ds = open_dataset(tmp_path / "direct.zarr")
    assert _frames_writable(ds.arrays["camera0_rgb"], ds.path)  # a later append writes its frame files too
    assert ds.n_steps == 5000 and ds.attrs["episodes"][0]["n_steps"] == 5000
    for key, value in rows.items():
        np.testing.assert_array_equal(ds.episode(0)[key], value.astype(ds.arrays[key].dtype))


def test_the_same_writer_appends_a_second_episode_through_zarr(tmp_path: Path) -> None:
    a, b = _rows(30, 1), _rows(20, 2)
    path = tmp_path / "d.zarr"
    with DatasetWriter(path) as ds:
        for source, rows in (("a", a), ("b", b)):
            with ds.episode({"source": source}) as ep:
                ep.append(rows)
            assert ds.attrs["n_episodes"] == (1 if source == "a" else 2)
    ds = open_dataset(path)
    assert ds.episode_ends.tolist() == [30, 50]
    np.testing.assert_array_equal(ds.episode(1)["camera0_rgb"], b["camera0_rgb"])
    np.testing.assert_array_equal(ds.episode(0)["tcp_pos"], a["tcp_pos"])


def test_a_failing_first_episode_after_frames_were_written_leaves_nothing(tmp_path: Path) -> None:
    rows = _rows(200, 3)
    path = tmp_path / "new.zarr"
    with DatasetWriter(path) as ds:
        with pytest.raises(DatasetError, match="rows have shape"):
            with ds.episode({"source": "a"}, flush_rows=16) as ep:
                ep.append(rows)
                ep.flush()  # frame chunk files written, the other rows held
                assert len(list((ds.path / "data" / "camera0_rgb").iterdir())) == 200
                ep.append({**_rows(5, 4), "tcp_pos": np.zeros((5, 4), np.float32)})
        assert not (ds.path / "data").exists() and ds.attrs["n_episodes"] == 0
        with ds.episode({"source": "b"}) as ep:  # the writer goes on, from nothing
            ep.append(_rows(7, 5))
    assert open_dataset(path).episode_ends.tolist() == [7]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".new.zarr.lock", "new.zarr"]
