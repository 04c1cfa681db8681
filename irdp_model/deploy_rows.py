"""Dataset-layout rows -> the runner's ObsRow, and a policy run over a sequence of rows.

`obs_row` is the one place that picks, from a row of the dataset contract (what
`irdp_data.live.LiveObservations` gives and the ingest stores), what a policy reads: the image
as stored and the wrench of `window.wrench_key`. The server and `irdp-data replay --actions-out`
both use it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.errors import ConfigError

__all__ = ["obs_row", "run_rows"]


def obs_row(row: dict[str, Any], wrench_key: str, use_images: bool) -> Any:
    """One contract row (arrays without the leading axis) -> ObsRow for a policy."""
    from irdp_model.inference import ObsRow

    if use_images and row.get("camera0_rgb") is None:
        raise ConfigError("observation: this policy reads images, the row has no camera0_rgb")
    return ObsRow(
        row.get("camera0_rgb") if use_images else None,
        np.asarray(row["tcp_pos"]),
        np.asarray(row["tcp_quat"]),
        np.asarray(row[wrench_key]),
    )


def run_rows(
    checkpoint: str | Path, rows: dict[str, np.ndarray], *, seed: int = 0, exec_horizon: int = 6, latency_steps: int = 1
) -> dict[str, np.ndarray]:
    """The runner's targets for each row in turn (one episode, reset with `seed`)."""
    from irdp_model.inference import InferenceConfig, make_runner
    from irdp_model.policy import Policy

    policy = Policy.load(checkpoint)
    w = policy.config.window
    runner = make_runner(policy, InferenceConfig(exec_horizon=exec_horizon, latency_steps=latency_steps, seed=seed))
    runner.reset(seed)
    out: dict[str, list[Any]] = {"pos_m": [], "quat_xyzw": [], "chunk_row": [], "fast_step": [], "refreshed": []}
    for r in range(len(rows["timestamp"])):
        row = {k: v[r] for k, v in rows.items()}
        t = runner.act(obs_row(row, w.wrench_key, w.use_images))
        for key in out:
            out[key].append(getattr(t, key))
    return {k: np.asarray(v) for k, v in out.items()}
