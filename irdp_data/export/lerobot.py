"""An irdp dataset -> a LeRobotDataset v3.0 directory (parquet + MP4), with pyarrow and PyAV.

  irdp-data export flip.zarr --format lerobot --out flip_lerobot --repo-id me/flip

Layout (checked against lerobot 0.6.1's and 0.4.4's source, both codebase "v3.0"):
  meta/info.json                        codebase_version, fps, features, path templates, totals
  meta/stats.json                       per feature min/max/mean/std/count/q01..q99 over the dataset
  meta/irdp.json                        ours: source dataset, repo id, action definition, stiffness
  meta/tasks.parquet                    task strings (the pandas index) -> task_index
  meta/episodes/chunk-000/file-000.parquet  one row per episode: length, tasks, file indices,
                                        dataset_from/to_index, video from/to_timestamp, stats/...
  data/chunk-CCC/file-FFF.parquet       one row per frame: the features + timestamp, frame_index,
                                        episode_index, index, task_index
  videos/<key>/chunk-CCC/file-FFF.mp4   episodes concatenated; frame k of a file at k / fps s
Files roll over to the next index at `data_files_size_in_mb` / `video_files_size_in_mb` (at an
episode boundary), file indices to the next chunk after `chunks_size` files, as LeRobot does.

`timestamp` is LeRobot's: seconds since the episode's start (frame_index / fps); the absolute
start (irdp's epoch seconds) is kept in the episodes table as `irdp/start_time_s` so an import
restores it, and so are the labels LeRobot has no field for (`irdp/success`, `irdp/tags`). Image
statistics are over at most `_STATS_FRAMES` frames an episode, scaled to [0, 1], shape (3, 1, 1),
as LeRobot computes them; quantiles are exact (numpy), not histogram estimates.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.errors import ConfigError, DatasetError
from irdp_data.export.common import ACTION_NAMES, dataset_rate_hz, episode_task, next_pose_action, staged_output
from irdp_data.store import open_dataset

__all__ = ["LerobotExportConfig", "export_lerobot", "CAMERA_KEY", "CODEBASE_VERSION", "FEATURE_MAP"]

CODEBASE_VERSION = "v3.0"
CAMERA_KEY = "observation.images.camera0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
_STATS_FRAMES = 100
_SLAB_ROWS = 64  # frames read from the dataset at a time

# LeRobot feature -> (irdp keys concatenated in this order, names of the columns).
FEATURE_MAP: dict[str, tuple[tuple[str, ...], list[str]]] = {
    "observation.state": (("tcp_pos", "tcp_quat"), ["x", "y", "z", "qx", "qy", "qz", "qw"]),
    "observation.wrench": (("wrench_tcp",), ["fx", "fy", "fz", "tx", "ty", "tz"]),
    "observation.wrench_world": (("wrench_world",), ["fx", "fy", "fz", "tx", "ty", "tz"]),
    "observation.stiffness": (("stiffness",), ["k_n_per_m"]),
    "observation.virtual_target": (("virtual_target",), ["x", "y", "z"]),
    "action": (("action",), ACTION_NAMES),
}
_INDEX_FEATURES = {  # LeRobot's DEFAULT_FEATURES
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}


@dataclass(frozen=True)
class LerobotExportConfig:
    """What `irdp-data export --format lerobot` can be told."""

    repo_id: str | None = None  # recorded in the dataset card fields; None: "local/<dataset name>"
    fps: int | None = None  # must equal the dataset's grid rate (no resampling); None: that rate
    task: str | None = None  # task string for episodes whose provenance has none; None: the dataset's name
    vcodec: str = "h264"  # FFmpeg encoder: h264 decodes everywhere; libsvtav1 is LeRobot's default
    crf: int = 18  # encoder quality (lower = closer to the source, larger files)
    robot_type: str | None = None
    chunks_size: int = 1000  # files per chunk folder
    data_files_size_in_mb: float = 100  # a data parquet file rolls over past this size (an int in LeRobot's own)
    video_files_size_in_mb: float = 200  # a video file rolls over past this size

    def __post_init__(self) -> None:
        if self.fps is not None and self.fps <= 0:
            raise ConfigError(f"fps: expected > 0, got {self.fps}")
        if min(self.chunks_size, self.data_files_size_in_mb, self.video_files_size_in_mb) <= 0:
            raise ConfigError("chunks_size, data_files_size_in_mb, video_files_size_in_mb: expected > 0")


def _stats(values: np.ndarray, axis: int | tuple[int, ...], keepdims: bool) -> dict[str, np.ndarray]:
    v = np.asarray(values, dtype=np.float64)
    out = {
        "min": v.min(axis=axis, keepdims=keepdims),
        "max": v.max(axis=axis, keepdims=keepdims),
        "mean": v.mean(axis=axis, keepdims=keepdims),
        "std": v.std(axis=axis, keepdims=keepdims),
        "count": np.array([v.shape[0]]),
    }
    for q in QUANTILES:
        out[f"q{int(round(q * 100)):02d}"] = np.quantile(v, q, axis=axis, keepdims=keepdims)
    return out


def _column_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's low-dimensional stats: over rows, shape (D,) (or (1,) for a scalar feature)."""
    return _stats(values, axis=0, keepdims=values.ndim == 1)


def _image_histogram(frames_rgb: np.ndarray) -> np.ndarray:
    """(3, 256) counts of each channel's values: image stats in one pass, summable over episodes."""
    flat = np.asarray(frames_rgb, dtype=np.uint8).reshape(-1, 3)
    return np.stack([np.bincount(flat[:, c], minlength=256) for c in range(3)])


def _image_stats(histogram: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot's image stats from channel histograms: per channel, scaled to [0, 1], shape (3, 1, 1).
    Quantiles are np.quantile's (linear between order statistics), read off the cumulative counts."""
    levels = np.arange(256) / 255.0
    count = histogram.sum(axis=1)
    mean = histogram @ levels / count
    out = {
        "min": np.array([levels[np.flatnonzero(h)[0]] for h in histogram]),
        "max": np.array([levels[np.flatnonzero(h)[-1]] for h in histogram]),
        "mean": mean,
        "std": np.sqrt(histogram @ levels**2 / count - mean**2).clip(0.0),
    }
    cum = np.cumsum(histogram, axis=1)
    for q in QUANTILES:
        pos = (count - 1) * q
        lo, hi = np.floor(pos).astype(int), np.ceil(pos).astype(int)
        v_lo = levels[[np.searchsorted(c, i, side="right") for c, i in zip(cum, lo, strict=True)]]
        v_hi = levels[[np.searchsorted(c, i, side="right") for c, i in zip(cum, hi, strict=True)]]
        out[f"q{int(round(q * 100)):02d}"] = v_lo + (pos - lo) * (v_hi - v_lo)
    return {k: v.reshape(3, 1, 1) for k, v in out.items()}  # "count" (frames) is the caller's


def _features(image_hw: tuple[int, int] | None, video: dict[str, Any] | None) -> dict[str, Any]:
    feats: dict[str, Any] = {}
    if image_hw is not None:
        feats[CAMERA_KEY] = {
            "dtype": "video",
            "shape": [*image_hw, 3],
            "names": ["height", "width", "channels"],
            "info": video,
        }
    for key, (_, names) in FEATURE_MAP.items():
        feats[key] = {"dtype": "float32", "shape": [len(names)], "names": names}
    for key, dtype in _INDEX_FEATURES.items():
        feats[key] = {"dtype": dtype, "shape": [1], "names": None}
    return feats


def _next_index(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    return (chunk + 1, 0) if file + 1 >= chunks_size else (chunk, file + 1)


def _tasks_table(tasks: list[str]) -> Any:
    """meta/tasks.parquet as pandas writes a DataFrame indexed by task (LeRobot reads it with
    pandas.read_parquet and looks tasks up by index), without importing pandas."""
    import pyarrow as pa

    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _row_arrays(ep: dict[str, np.ndarray], action: np.ndarray) -> dict[str, np.ndarray]:
    """LeRobot feature -> (n, D) float32 rows of one episode."""
    src = {**ep, "action": action}
    return {
        key: np.concatenate([np.asarray(src[k], np.float32).reshape(len(action), -1) for k in keys], axis=1)
        for key, (keys, _) in FEATURE_MAP.items()
    }


def _data_table(rows: dict[str, np.ndarray], index: dict[str, np.ndarray]) -> Any:
    import pyarrow as pa

    cols: dict[str, Any] = {}
    for key, v in rows.items():
        if v.shape[1] == 1:  # shape (1,) features are plain columns, as datasets.Value
            cols[key] = pa.array(v[:, 0], pa.float32())
        else:  # shape (D,): fixed-size lists, as datasets.Sequence(length=D)
            cols[key] = pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1), pa.float32()), v.shape[1])
    for key, v in index.items():
        cols[key] = pa.array(v, pa.float32() if key == "timestamp" else pa.int64())
    return pa.table(cols)


def _json_safe(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    return {f: {s: np.asarray(v).tolist() for s, v in d.items()} for f, d in stats.items()}


@dataclass
class _DataFiles:
    """data/chunk-CCC/file-FFF.parquet, rolled over to the next index at an episode boundary
    past `data_files_size_in_mb`."""

    stage: Path
    cfg: LerobotExportConfig
    at: tuple[int, int] = (0, 0)
    writer: Any = None
    path: Path | None = None

    def write(self, table: Any) -> tuple[int, int]:
        """Append one episode's rows; returns the (chunk, file) index they went to."""
        import pyarrow.parquet as pq

        if self.writer is not None and self.path.stat().st_size >= self.cfg.data_files_size_in_mb * 2**20:
            self.close()
            self.at = _next_index(*self.at, self.cfg.chunks_size)
        if self.writer is None:
            self.path = self.stage / DATA_PATH.format(chunk_index=self.at[0], file_index=self.at[1])
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(self.path, table.schema)
        self.writer.write_table(table)
        return self.at

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


@dataclass
class _VideoFiles:
    """videos/<key>/chunk-CCC/file-FFF.mp4, episodes concatenated and rolled over past
    `video_files_size_in_mb`; and the image statistics of the frames sampled on the way."""

    stage: Path
    cfg: LerobotExportConfig
    fps: int
    image_hw: tuple[int, int]
    at: tuple[int, int] = (0, 0)
    writer: Any = None
    info: dict[str, Any] | None = None  # the `info` block of the video feature
    n_sampled: int = 0
    histogram: np.ndarray = field(default_factory=lambda: np.zeros((3, 256), np.int64))  # over every episode

    def write(self, frames: Any, sl: slice) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """One episode's frames (`frames` the dataset's image array, rows `sl`), in slabs; returns
        its episodes-table columns and its image statistics."""
        from irdp_data.export.video import Mp4Writer, video_info

        if self.writer is not None and self.writer.size_bytes() >= self.cfg.video_files_size_in_mb * 2**20:
            self.close()
            self.at = _next_index(*self.at, self.cfg.chunks_size)
        if self.writer is None:
            path = self.stage / VIDEO_PATH.format(video_key=CAMERA_KEY, chunk_index=self.at[0], file_index=self.at[1])
            self.writer = Mp4Writer(path, self.fps, self.image_hw[1], self.image_hw[0], self.cfg.vcodec, self.cfg.crf)
            self.info = video_info(self.writer)
        start, length = self.writer.n_frames, sl.stop - sl.start
        picks = np.unique(np.linspace(0, length - 1, min(length, _STATS_FRAMES)).round().astype(int))
        histogram = np.zeros((3, 256), np.int64)
        for r0 in range(0, length, _SLAB_ROWS):  # memory stays flat on long episodes
            slab = np.asarray(frames[sl.start + r0 : sl.start + min(r0 + _SLAB_ROWS, length)])
            self.writer.write(slab)
            histogram += _image_histogram(slab[picks[(picks >= r0) & (picks < r0 + len(slab))] - r0])
        self.n_sampled += len(picks)
        self.histogram += histogram
        columns = {
            f"videos/{CAMERA_KEY}/chunk_index": self.at[0],
            f"videos/{CAMERA_KEY}/file_index": self.at[1],
            f"videos/{CAMERA_KEY}/from_timestamp": start / self.fps,
            f"videos/{CAMERA_KEY}/to_timestamp": (start + length) / self.fps,
        }
        return columns, {**_image_stats(histogram), "count": np.array([len(picks)])}

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


@dataclass
class _Export:
    """One export's state across its episodes: the files, the task list, every row for the
    dataset's statistics, and the episodes table."""

    ds: Any
    cfg: LerobotExportConfig
    fps: int
    action: np.ndarray
    data: _DataFiles
    videos: _VideoFiles | None
    tasks: list[str] = field(default_factory=list)
    all_rows: dict[str, list[np.ndarray]] = field(default_factory=dict)
    episode_rows: list[dict[str, Any]] = field(default_factory=list)

    def episode(self, e: int, fallback_task: str) -> None:
        ds, sl = self.ds, self.ds.episode_slice(e)
        length = sl.stop - sl.start
        ep = ds.episode(e, keys=[k for k in ds.keys if k != "camera0_rgb"])  # images go in slabs
        task = episode_task(ds.episode_info(e), fallback_task)
        if task not in self.tasks:
            self.tasks.append(task)
        rows = _row_arrays(ep, self.action[sl])
        index = {
            "timestamp": np.arange(length) / self.fps,
            "frame_index": np.arange(length),
            "episode_index": np.full(length, e),
            "index": np.arange(sl.start, sl.stop),
            "task_index": np.full(length, self.tasks.index(task)),
        }
        ep_stats = {k: _column_stats(v) for k, v in rows.items()}
        ep_stats.update({k: _column_stats(np.asarray(v, np.float64)) for k, v in index.items()})
        for k, v in {**rows, **index}.items():
            self.all_rows.setdefault(k, []).append(np.asarray(v))
        data_at = self.data.write(_data_table(rows, index))
        row: dict[str, Any] = {
            "episode_index": e,
            "tasks": [task],
            "length": length,
            "data/chunk_index": data_at[0],
            "data/file_index": data_at[1],
            "dataset_from_index": sl.start,
            "dataset_to_index": sl.stop,
        }
        if self.videos is not None:
            columns, ep_stats[CAMERA_KEY] = self.videos.write(ds.arrays["camera0_rgb"], sl)
            row.update(columns)
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        for feat, st in ep_stats.items():
            for name, value in st.items():
                row[f"stats/{feat}/{name}"] = np.asarray(value).tolist()
        row["irdp/start_time_s"] = float(ep["timestamp"][0])
        row["irdp/source"] = str(ds.episode_info(e).get("source", ""))
        # the labels LeRobot has no place for, so an import gives them back
        row["irdp/success"] = ds.episode_info(e).get("success")
        row["irdp/tags"] = [str(t) for t in ds.episode_info(e).get("tags") or []]
        self.episode_rows.append(row)

    def write_meta(self, stage: Path) -> None:
        """meta/: the episodes and tasks tables, stats.json, info.json and our irdp.json."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        ds, cfg = self.ds, self.cfg
        episodes = pa.Table.from_pylist(self.episode_rows)
        for name, kind in (("irdp/success", pa.bool_()), ("irdp/tags", pa.list_(pa.string()))):  # typed when unset
            episodes = episodes.set_column(episodes.column_names.index(name), name, episodes.column(name).cast(kind))
        path = stage / EPISODES_PATH.format(chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(episodes, path)
        pq.write_table(_tasks_table(self.tasks), stage / "meta" / "tasks.parquet")
        stats = {k: _column_stats(np.concatenate(v)) for k, v in self.all_rows.items()}
        if self.videos is not None:
            stats[CAMERA_KEY] = {**_image_stats(self.videos.histogram), "count": np.array([self.videos.n_sampled])}
        (stage / "meta" / "info.json").write_text(json.dumps(self.info(), indent=4))
        (stage / "meta" / "stats.json").write_text(json.dumps(_json_safe(stats), indent=4))
        irdp = {
            "repo_id": cfg.repo_id or f"local/{ds.path.name.removesuffix('.zarr')}",
            "source": str(ds.path),
            "action": "next-step TCP pose [x, y, z, qx, qy, qz, qw]: row t+1 of the episode, last row repeated",
            "stiffness_params": ds.attrs.get("stiffness_params"),
        }
        # ours, beside LeRobot's files (its info.json loader warns about keys it does not know)
        (stage / "meta" / "irdp.json").write_text(json.dumps(irdp, indent=4))

    def info(self) -> dict[str, Any]:
        ds, cfg, videos = self.ds, self.cfg, self.videos
        return {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": cfg.robot_type,
            "total_episodes": ds.n_episodes,
            "total_frames": ds.n_steps,
            "total_tasks": len(self.tasks),
            "chunks_size": cfg.chunks_size,
            "data_files_size_in_mb": cfg.data_files_size_in_mb,
            "video_files_size_in_mb": cfg.video_files_size_in_mb,
            "fps": self.fps,
            "splits": {"train": f"0:{ds.n_episodes}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if videos is not None else None,
            "features": _features(videos.image_hw if videos else None, videos.info if videos else None),
        }


def export_lerobot(
    dataset: str | Path,
    out: str | Path,
    cfg: LerobotExportConfig = LerobotExportConfig(),
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Write `dataset` as a LeRobotDataset v3.0 directory at `out`; returns `out`."""
    from tqdm import tqdm

    ds = open_dataset(dataset)
    if ds.n_episodes == 0:
        raise DatasetError(f"{ds.path}: no committed episodes to export")
    rate = dataset_rate_hz(ds.attrs)
    fps = cfg.fps if cfg.fps is not None else int(round(rate))
    if abs(fps - rate) > 1e-9:
        raise ConfigError(f"--fps: expected the dataset's grid rate {rate:g} Hz (no resampling), got {fps}")
    fallback_task = cfg.task or ds.path.name.removesuffix(".zarr")
    n = ds.n_steps
    action = next_pose_action(ds.arrays["tcp_pos"][:n], ds.arrays["tcp_quat"][:n], ds.episode_ends)
    with staged_output(out, overwrite, ds.path) as stage:
        image_hw = tuple(ds.arrays["camera0_rgb"].shape[1:3]) if "camera0_rgb" in ds.arrays else None
        videos = _VideoFiles(stage, cfg, fps, image_hw) if image_hw is not None else None
        export = _Export(ds, cfg, fps, action, _DataFiles(stage, cfg), videos)
        bar = tqdm(
            total=n, unit="step", desc="export lerobot", disable=not progress or None, file=sys.stderr, leave=False
        )
        try:
            for e in range(ds.n_episodes):
                export.episode(e, fallback_task)
                bar.update(ds.episode_slice(e).stop - ds.episode_slice(e).start)
        finally:
            bar.close()
            export.data.close()
            if videos is not None:
                videos.close()
        export.write_meta(stage)
    return Path(out)
