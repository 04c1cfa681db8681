"""An irdp dataset -> diffusion_policy's ReplayBuffer layout in Zarr format 2.

  irdp-data export flip.zarr --format dp --out flip_dp.zarr

diffusion_policy, reactive_diffusion_policy and ImplicitRDP's code pin zarr 2.x, which cannot
open our Zarr v3 store; zarr 3 writes format 2 itself (`zarr_format=2`). The layout is the
ReplayBuffer's: `data/<key>` time-major, episodes concatenated, `meta/episode_ends` (int64,
cumulative, exclusive), compressed with ReplayBuffer's default codec (Blosc lz4, clevel 5, no
shuffle). Every irdp array keeps its key; `data/action` is added (see `common.next_pose_action`).
Image arrays are chunked one frame per chunk, low-dimensional ones `_LOWDIM_CHUNK_ROWS` rows.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import zarr
from numcodecs import Blosc

from irdp_data.export.common import ACTION_NAMES, next_pose_action, staged_output
from irdp_data.store import open_dataset

__all__ = ["export_dp", "DP_COMPRESSOR"]

# diffusion_policy's ReplayBuffer.resolve_compressor('default').
DP_COMPRESSOR = Blosc(cname="lz4", clevel=5, shuffle=Blosc.NOSHUFFLE)
_LOWDIM_CHUNK_ROWS = 10_000
_IMAGE_SLAB_ROWS = 64  # frames copied at a time


def _create(group: zarr.Group, key: str, shape: tuple[int, ...], dtype: np.dtype) -> zarr.Array:
    chunks = (1,) + shape[1:] if len(shape) == 4 else (min(max(shape[0], 1), _LOWDIM_CHUNK_ROWS),) + shape[1:]
    return group.create_array(key, shape=shape, dtype=dtype, chunks=chunks, compressors=DP_COMPRESSOR)


def export_dp(dataset: str | Path, out: str | Path, overwrite: bool = False, progress: bool = True) -> Path:
    """Write `dataset` as a diffusion_policy ReplayBuffer Zarr (format 2) at `out`; returns `out`."""
    from tqdm import tqdm

    ds = open_dataset(dataset)
    n = ds.n_steps
    action = next_pose_action(ds.arrays["tcp_pos"][:n], ds.arrays["tcp_quat"][:n], ds.episode_ends)
    with staged_output(out, overwrite, ds.path) as stage:
        root = zarr.open_group(store=str(stage), mode="w", zarr_format=2)
        data, meta = root.require_group("data"), root.require_group("meta")
        root.attrs.put(
            {
                "irdp_source": str(ds.path),
                "irdp_format_version": ds.attrs.get("irdp_format_version"),
                "action": "next-step TCP pose [x, y, z, qx, qy, qz, qw]: row t+1 of the episode, last row repeated",
                "action_names": ACTION_NAMES,
                "stiffness_params": ds.attrs.get("stiffness_params"),
                "episodes": ds.attrs.get("episodes", [])[: ds.n_episodes],
            }
        )
        _create(data, "action", action.shape, action.dtype)[:] = action
        ends = meta.create_array(
            "episode_ends",
            shape=(ds.n_episodes,),
            dtype="int64",
            chunks=(max(ds.n_episodes, 1),),
            compressors=DP_COMPRESSOR,
        )
        ends[:] = ds.episode_ends
        targets = {k: _create(data, k, (n, *a.shape[1:]), a.dtype) for k, a in ds.arrays.items()}
        quiet = not progress or None  # None: tqdm's own "only on a terminal"
        bar = tqdm(total=n * len(targets), unit="row", desc="export dp", disable=quiet, file=sys.stderr, leave=False)
        with bar:
            for key, arr in ds.arrays.items():  # in slabs: memory stays flat however long the dataset
                step = _IMAGE_SLAB_ROWS if arr.ndim == 4 else _LOWDIM_CHUNK_ROWS  # whole target chunks
                for r0 in range(0, n, step):
                    targets[key][r0 : r0 + step] = np.asarray(arr[r0 : min(r0 + step, n)])
                    bar.update(min(step, n - r0))
    return Path(out)
