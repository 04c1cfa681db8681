"""The wrench at its recorded rate, kept beside the 10 Hz grid (`irdp-data ingest --keep-raw-wrench`).

Layout (docs/dataset.md, "Raw-rate wrench"):
  raw/wrench_tcp  (M, 6) float32  Fx,Fy,Fz [N], Tx,Ty,Tz [N m] in the TCP frame, sign applied
  raw/wrench_t    (M,)   float64  header stamps (offset applied, repaired like the grid's), epoch s
Episodes' samples are concatenated; each episode's provenance holds its slice,
`raw_wrench: {start, stop, rate_hz}`. The provenance is committed with the episode (the store's
commit point), so rows past the committed slices are scratch space that the next episode
overwrites: a crash or a refused input leaves nothing a reader can see. An episode's samples are
those stamped in (t_first_row - one grid period, t_last_row], what a fast loop running between
the grid's rows has seen.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from irdp_data.errors import ConfigError
from irdp_data.sync import GridSync

__all__ = ["RawWrenchTap", "raw_slice", "episode_raw_wrench", "append_raw", "keep_raw_from_sync", "copy_raw"]

_CHUNK_ROWS = 65536


class RawWrenchTap(GridSync):
    """The ingest's grid, also keeping every cleaned wrench sample it is given."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.raw_t_ns: list[int] = []
        self.raw_wrench: list[Any] = []

    def add_wrench(self, t_ns: int, wrench6: Any) -> None:
        self.raw_t_ns.append(int(t_ns))
        self.raw_wrench.append(wrench6)
        super().add_wrench(t_ns, wrench6)

    def add_wrenches(self, t_ns: list[int], wrench6: list[Any]) -> None:  # the ingest's bulk path
        self.raw_t_ns.extend(int(t) for t in t_ns)
        self.raw_wrench.extend(wrench6)
        super().add_wrenches(t_ns, wrench6)


def raw_slice(provenance: dict[str, Any]) -> slice | None:
    info = provenance.get("raw_wrench")
    return slice(int(info["start"]), int(info["stop"])) if isinstance(info, dict) else None


def episode_raw_wrench(ds: Any, index: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(stamps [s], wrench (n, 6)) of episode `index` of an open Dataset, None if it kept none."""
    sl = raw_slice(ds.episode_info(index))
    if sl is None or "raw" not in ds.group:
        return None
    return np.asarray(ds.group["raw/wrench_t"][sl]), np.asarray(ds.group["raw/wrench_tcp"][sl])


def _next_start(writer: Any) -> int:
    stops = [s.stop for s in map(raw_slice, writer.attrs["episodes"]) if s is not None]
    return max(stops, default=0)


def append_raw(writer: Any, ep: Any, t_s: np.ndarray, wrench_tcp: np.ndarray, rate_hz: float) -> None:
    """Write one episode's raw samples past the committed ones; call inside `writer.episode()`."""
    from irdp_data.zarr_codecs import lowdim_codecs

    group = writer.group
    raw = group.require_group("raw")
    start = _next_start(writer)
    n = len(t_s)
    for key, value, trailing in (
        ("wrench_t", np.asarray(t_s, np.float64), ()),
        ("wrench_tcp", np.asarray(wrench_tcp, np.float32), (6,)),
    ):
        if key not in raw:
            raw.create_array(
                key,
                shape=(0, *trailing),
                dtype=value.dtype,
                chunks=(_CHUNK_ROWS, *trailing),
                compressors=lowdim_codecs(value.dtype.itemsize)[-1],
                chunk_key_encoding={"name": "default", "separator": "."},
            )
        arr = raw[key]
        arr.resize((start + n, *trailing))
        if n:
            arr[start : start + n] = value
    ep.provenance["raw_wrench"] = {"start": start, "stop": start + n, "rate_hz": rate_hz}


def keep_raw_from_sync(writer: Any, ep: Any, sync: RawWrenchTap, sign: int, wrench_frame: str, file: str) -> None:
    """At the end of an ingest: the episode's raw samples (its grid span) into the dataset."""
    if wrench_frame != "tcp":
        raise ConfigError(
            f"{file}: --keep-raw-wrench: the sensor reports in the {wrench_frame} frame; only TCP-frame sensors are kept raw"
        )
    t = np.asarray(sync.raw_t_ns, np.int64)
    w = sign * np.asarray(sync.raw_wrench, np.float64).reshape(len(t), 6)
    t_end = sync.t0_ns + (sync.rows_emitted - 1) * sync.period_ns
    keep = (t > sync.t0_ns - sync.period_ns) & (t <= t_end)
    span_s = (t[keep][-1] - t[keep][0]) * 1e-9 if keep.sum() > 1 else 0.0
    rate = (keep.sum() - 1) / span_s if span_s > 0 else 0.0
    append_raw(writer, ep, t[keep] * 1e-9, w[keep], round(float(rate), 1))


def copy_raw(src: Any, index: int, writer: Any, ep: Any, rows: slice | None, period_s: float) -> None:
    """Inside copy_episode: the raw samples of the copied rows (all, or those of `rows`, a slice
    of the source's rows in dataset indices)."""
    got = episode_raw_wrench(src, index)
    if got is None:
        ep.provenance.pop("raw_wrench", None)
        return
    t, w = got
    if rows is not None:
        stamps = np.asarray(src.arrays["timestamp"][rows])
        keep = (t > stamps[0] - period_s) & (t <= stamps[-1])
        t, w = t[keep], w[keep]
    append_raw(writer, ep, t, w, src.episode_info(index)["raw_wrench"].get("rate_hz", 0.0))
