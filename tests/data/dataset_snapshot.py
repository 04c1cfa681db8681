"""What a reader of a dataset can see, as comparable values (for "the dataset is unchanged" checks)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from irdp_data.store import open_dataset


def snapshot(path: Path) -> dict:
    """The committed rows of every array, the episode ends and the attributes."""
    ds = open_dataset(path)
    out = {"attrs": json.dumps(ds.attrs, sort_keys=True), "ends": ds.episode_ends.tolist()}
    for k in ds.keys:
        out[k] = np.asarray(ds.arrays[k][: ds.n_steps]).tobytes()
    return out
