"""One recording -> several episodes: cuts at pose-stream gaps or at a Bool/button topic's edges,
and trimming of the still start and end of a demo (docs/dataset.md, "Segments").

- `--split-on-gap S`: the pose topic's messages are read once (log times, undecoded); wherever
  two consecutive ones are more than S seconds apart the recording is cut, and each stretch
  between cuts is ingested as its own episode.
- `--split-topic T`: a std_msgs/Bool (`data`) or sensor_msgs/Joy (any button) topic; each stretch
  from a rising edge (True) to the next falling edge (False, or the end) is an episode.
  Edges are taken at the messages' log times.
- `--trim-static`: the rows at the start and at the end of an episode where the TCP is still
  (speed below --trim-speed) and untouched (|force| below --trim-force) are dropped.
Each segment is ingested with the normal pipeline over its time window (every check applies to
it alone) into a private one-episode stage beside the dataset, then its kept rows are copied into
the dataset. Its provenance says `segment` (how it was cut, its index and log-time window) and
`time_range_s` (the stamps of its first and last kept rows); the source's sha256 plus `segment`
identify it, so re-ingesting the same file with the same options is a no-op.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.errors import ConfigError, MissingStreamError
from irdp_data.ingest.report import IngestReport
from irdp_data.ingest_config import IngestConfig, with_scaled_decode

__all__ = ["segmenting", "split_on_gaps", "split_on_edges", "static_trim", "ingest_segmented"]


def segmenting(cfg: IngestConfig) -> bool:
    return cfg.split_on_gap_s is not None or cfg.split_topic is not None or cfg.trim_static


def split_on_gaps(log_t_ns: np.ndarray, gap_s: float) -> list[tuple[int, int]]:
    """[first, last] log-time windows of the stretches between gaps longer than `gap_s`."""
    t = np.sort(np.asarray(log_t_ns, dtype=np.int64))
    if len(t) == 0:
        return []
    cuts = np.flatnonzero(np.diff(t) > round(gap_s * 1e9))
    starts = np.concatenate([[0], cuts + 1])
    ends = np.concatenate([cuts, [len(t) - 1]])
    return [(int(t[a]), int(t[b])) for a, b in zip(starts, ends)]


def split_on_edges(log_t_ns: np.ndarray, on: np.ndarray, end_ns: int) -> list[tuple[int, int]]:
    """Windows from each rising edge of `on` to the next falling edge (or `end_ns`)."""
    windows, start = [], None
    for t, value in zip(np.asarray(log_t_ns, dtype=np.int64), np.asarray(on, dtype=bool)):
        if value and start is None:
            start = int(t)
        elif not value and start is not None:
            windows.append((start, int(t)))
            start = None
    if start is not None:
        windows.append((start, int(end_ns)))
    return windows


def static_trim(
    t_s: np.ndarray, tcp_pos_m: np.ndarray, force_n: np.ndarray, speed_m_s: float, force_limit_n: float
) -> slice:
    """Rows to keep: from the first to the last row where the TCP moves faster than `speed_m_s`
    or the force exceeds `force_limit_n` (one row of margin each side); all rows if none does."""
    n = len(t_s)
    if n < 3:
        return slice(0, n)
    dt = np.maximum(np.diff(t_s), 1e-9)
    speed = np.linalg.norm(np.diff(tcp_pos_m, axis=0), axis=1) / dt
    speed = np.concatenate([speed[:1], np.maximum(speed[:-1], speed[1:]), speed[-1:]])  # speed at each row
    active = (speed > speed_m_s) | (np.linalg.norm(force_n, axis=1) > force_limit_n)
    idx = np.flatnonzero(active)
    if len(idx) == 0:
        return slice(0, n)
    return slice(max(int(idx[0]) - 1, 0), min(int(idx[-1]) + 2, n))


def _windows(path: Path, cfg: IngestConfig) -> tuple[list[tuple[int, int] | None], str | None]:
    """The log-time windows to ingest (None: the whole recording) and how they were cut."""
    from irdp_data.ingest.pipeline import _open
    from irdp_data.ingest.streams import select_streams

    if cfg.split_on_gap_s is None and cfg.split_topic is None:
        return [None], None
    with _open(path, cfg.salvage) as rec:
        if cfg.split_topic is not None:
            topics = {t.name: t for t in rec.topics}
            if cfg.split_topic not in topics:
                raise MissingStreamError(f"--split-topic: no topic {cfg.split_topic} (has {sorted(topics)})", file=path)
            times, values = [], []
            for msg in rec.messages([cfg.split_topic]):
                value = msg.msg.data if hasattr(msg.msg, "data") else any(getattr(msg.msg, "buttons", []))
                times.append(msg.log_t_ns)
                values.append(bool(value))
            return list(split_on_edges(np.array(times), np.array(values), rec.end_ns)), f"topic {cfg.split_topic}"
        pose_topic = select_streams(rec, cfg).topics["pose"]
        times = [r.log_t_ns for r in rec.raw_messages([pose_topic])]
        return list(split_on_gaps(np.array(times), cfg.split_on_gap_s)), f"gap {cfg.split_on_gap_s:g} s in {pose_topic}"


def ingest_segmented(path: str | Path, writer: Any, cfg: IngestConfig, *, progress: bool = True) -> list[IngestReport]:
    """Ingest one recording as one episode per segment (trimmed if asked) into `writer`."""
    from irdp_data.ingest.digest import digest_started, hashing
    from irdp_data.ingest.pipeline import check_dataset_config

    path = Path(path)
    if not path.exists():
        raise MissingStreamError("no such file or directory", file=path)
    if cfg.jobs > 1:
        raise ConfigError("--split-on-gap / --split-topic / --trim-static: expected --jobs 1")
    cfg = with_scaled_decode(cfg, writer.attrs.get("ingest_config"))  # the target's, not its stages'
    check_dataset_config(writer, cfg)
    with digest_started(path, shared=True):  # hashed once: here and for every segment's episode
        sha256 = hashing(path).result()[0]
        windows, how = _windows(path, cfg)
        if not windows:
            raise MissingStreamError(f"no segment found ({how})", file=path)
        return [_segment_report(path, writer, cfg, sha256, how, k, windows, progress) for k in range(len(windows))]


def _segment_report(
    path: Path, writer: Any, cfg: IngestConfig, sha256: str, how: str, k: int, windows: list[Any], progress: bool
) -> IngestReport:
    """Segment `k`'s episode, or "skipped" when this recording's segment is stored already."""
    window = windows[k]
    segment = {
        "by": how,
        "index": k,
        "of": len(windows),
        "log_window_ns": list(window) if window else None,
        "trim_static": cfg.trim_static,
    }
    stored = [
        i
        for i, ep in enumerate(writer.attrs["episodes"])
        if ep.get("sha256") == sha256 and ep.get("segment") == segment
    ]
    if stored:
        msg = f"skipped {path} segment {k}: already in {writer.target} as episode {stored[0]}"
        return IngestReport(str(path), "skipped", msg, episode=stored[0])
    return _ingest_segment(path, writer, cfg, segment, window, progress)


def _ingest_segment(
    path: Path, writer: Any, cfg: IngestConfig, segment: dict[str, Any], window: Any, progress: bool
) -> IngestReport:
    """One segment through the whole pipeline into a private stage, then its kept rows into `writer`."""
    from irdp_data.ingest.pipeline import ingest_file
    from irdp_data.ingest.stages import remove_stage
    from irdp_data.store import DatasetWriter, copy_episode, open_dataset, stage_name

    stage = stage_name(writer.target, os.getpid())  # removed by the next writer if this process dies
    try:
        with DatasetWriter(stage) as sw:
            report = ingest_file(
                path, sw, cfg, progress=progress, window_ns=window, image_size_wh=writer.image_size("camera0_rgb")
            )
        src = open_dataset(stage)
        rows = slice(0, src.n_steps)
        if cfg.trim_static:
            ep = src.episode(0, ["timestamp", "tcp_pos", "wrench_world"])
            rows = static_trim(
                ep["timestamp"], ep["tcp_pos"], ep["wrench_world"][:, :3], cfg.trim_speed_m_s, cfg.trim_force_n
            )
        t = np.asarray(src.arrays["timestamp"][rows])
        prov = {**src.episode_info(0), "segment": segment, "time_range_s": [float(t[0]), float(t[-1])]}
        if cfg.trim_static:
            prov["trimmed_rows"] = [rows.start, src.n_steps - rows.stop]
        copy_episode(src, 0, writer, provenance=prov, rows=rows)
    finally:
        remove_stage(stage)
    episode = int(writer.attrs["n_episodes"]) - 1
    n = rows.stop - rows.start
    trim = f", trimmed {rows.start} + {src.n_steps - rows.stop} still rows" if cfg.trim_static else ""
    msg = (
        f"ingested {path} segment {segment['index'] + 1}/{segment['of']}: episode {episode}, {n} steps, "
        f"t {t[0]:.2f}..{t[-1]:.2f} s{trim}"
    )
    return IngestReport(str(path), "ingested", msg, n, episode, report.seconds, report.warnings, prov)
