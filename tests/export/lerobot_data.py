"""Reading a LeRobot v3.0 export back with pyarrow and PyAV only (what the tests compare)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

# Video round trip: h264 at crf 18 with 4:2:0 chroma on 48x48 simulator frames measured a mean
# absolute error of 3.1 grey levels (worst frame 3.6); 6 leaves room for encoder versions, and
# a wrong or shifted frame is caught separately (it is much further from the source).
VIDEO_MEAN_ABS_TOLERANCE = 6.0


def info(root: Path) -> dict:
    return json.loads((root / "meta" / "info.json").read_text())


def data_table(root: Path) -> dict[str, np.ndarray]:
    """All data parquet files, concatenated in file order, as numpy ((n,) or (n, D))."""
    files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    tables = [pq.read_table(f) for f in files]
    out = {}
    for name in tables[0].column_names:
        parts = []
        for t in tables:
            col = t.column(name).combine_chunks()
            if hasattr(col.type, "list_size"):
                parts.append(col.flatten().to_numpy().reshape(len(col), col.type.list_size))
            else:
                parts.append(col.to_numpy())
        out[name] = np.concatenate(parts)
    return out


def episodes_table(root: Path) -> list[dict]:
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    return sorted((r for f in files for r in pq.read_table(f).to_pylist()), key=lambda r: r["episode_index"])


def frame_errors(decoded: np.ndarray, source: np.ndarray) -> np.ndarray:
    """Mean absolute error of each frame, in grey levels."""
    return np.abs(decoded.astype(np.int16) - source.astype(np.int16)).mean(axis=(1, 2, 3))
