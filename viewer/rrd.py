"""Read a saved `.rrd` back into numpy, per entity and component (tests, `make demo` checks, scripts).

Uses the SDK's chunk reader (`rerun.chunk.RrdReader`): every chunk of the first recording store is
turned into per-row numpy values, and the chunks of one entity are joined and sorted by time.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.errors import DatasetError
from viewer import entities as ent

__all__ = ["ComponentColumn", "EntityData", "read_rrd"]


@dataclass
class ComponentColumn:
    """One component's rows: index values per timeline and one value per row."""

    times: dict[str, np.ndarray] = field(default_factory=dict)  # timeline -> (rows,) int64 (ns for timestamps)
    values: list[Any] = field(default_factory=list)  # numpy array (or list of str) per row

    @property
    def n_rows(self) -> int:
        return len(self.values)

    def stacked(self) -> np.ndarray:
        """(rows, ...) array; every row must have the same shape."""
        return np.stack([np.asarray(v) for v in self.values])


@dataclass
class EntityData:
    temporal: dict[str, ComponentColumn] = field(default_factory=dict)  # "Scalars:scalars" -> rows
    static: dict[str, Any] = field(default_factory=dict)  # last static value of each component


def _to_numpy(arr: Any) -> Any:
    """A pyarrow array of one row's component batch -> flat numpy (k-wide rows for fixed-size lists)."""
    import pyarrow as pa

    width = None
    while pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
        if pa.types.is_fixed_size_list(arr.type):
            width = arr.type.list_size
        arr = arr.flatten()
    if not (pa.types.is_integer(arr.type) or pa.types.is_floating(arr.type) or pa.types.is_boolean(arr.type)):
        return arr.to_pylist()
    out = arr.to_numpy(zero_copy_only=False)
    return out.reshape(-1, width) if width else out


def read_rrd(path: str | Path) -> dict[str, EntityData]:
    """Entity path (without the leading '/') -> its temporal and static components."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such .rrd file")
    out: dict[str, EntityData] = {}
    for chunk in RrdReader(path).stream():
        entity = out.setdefault(chunk.entity_path.lstrip("/"), EntityData())
        batch = chunk.to_record_batch()
        timelines = set(chunk.timeline_names)
        times = {}
        for name in timelines:
            col = batch.column(name)
            times[name] = col.cast(pa.int64()).to_numpy() if pa.types.is_timestamp(col.type) else col.to_numpy()
        for name in batch.schema.names:
            if name in timelines or name.startswith("rerun."):
                continue
            col = batch.column(name)
            rows = [None if col[i].values is None else _to_numpy(col[i].values) for i in range(len(col))]
            if chunk.is_static:
                entity.static[name] = rows[-1]
                continue
            column = entity.temporal.setdefault(name, ComponentColumn())
            for tl, values in times.items():
                column.times[tl] = np.concatenate([column.times.get(tl, np.zeros(0, np.int64)), values])
            column.values.extend(rows)
    for entity in out.values():
        for column in entity.temporal.values():
            _sort_by_time(column)
    return out


def _sort_by_time(column: ComponentColumn) -> None:
    key = column.times.get(ent.TIME)
    if key is None:
        key = next(iter(column.times.values()), None)
    if key is None:
        return
    order = np.argsort(key, kind="stable")
    column.times = {tl: v[order] for tl, v in column.times.items()}
    column.values = [column.values[i] for i in order]
