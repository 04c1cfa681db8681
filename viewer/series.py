"""Columnar logging helpers shared by the dataset and raw-recording views.

Everything goes through `rr.send_columns`: one call per entity for a whole episode (images and
long raw streams in blocks), which is what keeps logging far below a second per minute of data
(benchmarks/viz.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from irdp_data.compliance import StiffnessParams
from viewer import entities as ent

__all__ = [
    "AXIS_COLORS",
    "IMAGE_BLOCK_BYTES",
    "time_indexes",
    "send_series",
    "send_force_norm",
    "send_thresholds",
    "stiffness_colors",
    "blob_array",
    "row_blocks",
]

# Images are sent in blocks of about this many bytes. One send of a whole episode's frames makes
# one huge chunk that the SDK then handles slowly: 139 MB of 320x240 frames took 7.2 s in one
# send, 0.4-0.6 s in 0.25-1 MiB blocks (benchmarks/viz.py, docs/viewer.md).
IMAGE_BLOCK_BYTES = 256 << 10

AXIS_COLORS = [(230, 60, 60), (60, 170, 60), (60, 100, 230)]  # x red, y green, z blue: like the frame axes
_SOFT_RGB = np.array([240, 120, 30], np.float64)  # k_min: orange
_STIFF_RGB = np.array([40, 90, 220], np.float64)  # k_max: blue


def time_indexes(t_ns: np.ndarray, step: np.ndarray | None = None) -> list[Any]:
    """Index columns for `send_columns`: recording time (and the grid step when given)."""
    import rerun as rr

    indexes = [rr.TimeColumn(ent.TIME, timestamp=np.asarray(t_ns, np.int64).astype("datetime64[ns]"))]
    if step is not None:
        indexes.append(rr.TimeColumn(ent.STEP, sequence=np.asarray(step, np.int64)))
    return indexes


def send_series(
    rec: Any,
    entity: str,
    indexes: list[Any],
    values: np.ndarray,
    names: Sequence[str],
    colors: Sequence[tuple[int, int, int]] | None = None,
) -> None:
    """One time series entity with one scalar per column of `values` (N,) or (N, k), named for the legend."""
    import rerun as rr

    values = np.asarray(values, np.float64)
    if values.ndim == 1:
        values = values[:, None]
    if values.shape[1] != len(names):
        raise ValueError(f"{entity}: {values.shape[1]} columns but {len(names)} names")
    rec.log(entity, rr.SeriesLines(names=list(names), colors=colors), static=True)
    rec.send_columns(entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values))


def send_force_norm(
    rec: Any,
    entity: str,
    t_ns: np.ndarray,
    force_norm_n: np.ndarray,
    params: StiffnessParams | None,
    step: np.ndarray | None = None,
) -> None:
    """|f| [N] under `entity`/norm; with `params`, also f_min and f_max spanning the same time range."""
    send_series(rec, f"{entity}/norm", time_indexes(t_ns, step), force_norm_n, ["|f| [N]"], [(30, 30, 30)])
    if params is not None:
        ends = None if step is None else [step[0], step[-1]]
        send_thresholds(rec, entity, [t_ns[0], t_ns[-1]], params, ends)


def send_thresholds(
    rec: Any, entity: str, t_ends_ns: Sequence[int], params: StiffnessParams, step_ends: Sequence[int] | None = None
) -> None:
    """f_min and f_max [N] as flat lines from the first to the last time, under `entity`/f_min, /f_max."""
    ends = np.asarray(t_ends_ns, np.int64)
    steps = None if step_ends is None else np.asarray(step_ends, np.int64)
    for name, value, color in (("f_min", params.f_min_n, (60, 170, 60)), ("f_max", params.f_max_n, (230, 60, 60))):
        send_series(rec, f"{entity}/{name}", time_indexes(ends, steps), np.full(2, value), [f"{name} [N]"], [color])


def blob_array(rows: np.ndarray | Sequence[bytes]) -> Any:
    """Image or file bytes, one blob per row, as the Arrow list<uint8> the SDK takes as is.

    The SDK's own conversion of a numpy buffer copies it twice in Python (~0.5 s for 3 minutes of
    96x96 frames); an Arrow array of the right type is passed through without a copy.
    """
    import pyarrow as pa
    import rerun as rr

    if isinstance(rows, np.ndarray):
        flat = np.ascontiguousarray(rows, dtype=np.uint8).reshape(len(rows), -1)
        offsets = np.arange(0, flat.size + 1, max(flat.shape[1], 1), dtype=np.int32)[: len(rows) + 1]
        values = flat.reshape(-1)
    else:
        offsets = np.concatenate([[0], np.cumsum([len(b) for b in rows])]).astype(np.int32)
        values = np.frombuffer(b"".join(rows), dtype=np.uint8)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(values), type=rr.components.BlobBatch._ARROW_DATATYPE)


def row_blocks(n_rows: int, row_bytes: int, max_bytes: int = IMAGE_BLOCK_BYTES) -> list[slice]:
    """Row ranges of at most `max_bytes` each (at least one row per range)."""
    step = max(1, max_bytes // max(row_bytes, 1))
    return [slice(i, min(i + step, n_rows)) for i in range(0, n_rows, step)]


def stiffness_colors(stiffness_n_per_m: np.ndarray, params: StiffnessParams) -> np.ndarray:
    """(N, 4) uint8 RGBA: orange at k_min (soft) to blue at k_max (stiff), on a log scale."""
    k = np.clip(np.asarray(stiffness_n_per_m, np.float64), params.k_min_n_per_m, params.k_max_n_per_m)
    span = np.log(params.k_max_n_per_m / params.k_min_n_per_m)
    a = np.log(k / params.k_min_n_per_m) / span if span > 0 else np.ones_like(k)
    rgb = (1.0 - a)[:, None] * _SOFT_RGB + a[:, None] * _STIFF_RGB
    return np.concatenate([rgb.round().astype(np.uint8), np.full((len(k), 1), 255, np.uint8)], axis=1)
