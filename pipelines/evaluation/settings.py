"""What an evaluation reads from the training dataset and the checkpoint: camera and image size,
wrench window, JPEG decoding, stiffness parameters and the recorded seeds."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from irdp_data.errors import ConfigError

__all__ = ["checkpoint_scaled_decode", "dataset_settings", "recorded_seed"]


def checkpoint_scaled_decode(checkpoint: str | Path | None) -> bool:
    """Whether the checkpoint's training dataset had its JPEGs decoded scaled (the ingest
    configuration irdp-train stores in config.json); a checkpoint from before it stored one, or
    a served policy: scaled, what an ingest does by default now."""
    from irdp_data.ingest_config import stored_scaled_decode
    from irdp_data.live import ingest_config_from

    if checkpoint is None:
        return True
    try:
        return stored_scaled_decode(ingest_config_from(checkpoint))
    except ConfigError:  # none stored
        return True


def dataset_settings(data: Path) -> dict[str, Any]:
    """Camera size, stored image size, wrench window, stiffness parameters and recorded seeds of a training dataset."""
    from irdp_data.ingest_config import stored_scaled_decode
    from irdp_data.store import open_dataset
    from viewer.dataset_view import stiffness_params_from_attrs

    ds = open_dataset(data)
    out: dict[str, Any] = {"seeds": set(), "stiffness": stiffness_params_from_attrs(ds.attrs)}
    if "camera0_rgb" in ds.arrays:
        h, w = ds.arrays["camera0_rgb"].shape[1:3]
        out["image_size"] = (int(w), int(h))
    eps = ds.attrs.get("episodes", [])
    ingest = ds.attrs.get("ingest_config", {})
    out["wrench_mean_s"] = float(ingest.get("wrench_mean_s", 0.0) or 0.0)
    out["jpeg_scaled_decode"] = stored_scaled_decode(ingest)
    out["camera_size"] = None if ingest.get("image_size") else out.get("image_size")
    out["seeds"] = {seed for seed in map(recorded_seed, eps) if seed is not None}
    return out


def recorded_seed(episode: dict[str, Any]) -> int | None:
    """The sim seed of a dataset episode, from its recording's `irdp_sim` metadata record. Datasets
    ingested before the ingest kept metadata fall back to the recorder's `<task>_<seed>` file name."""
    if "metadata" in episode:
        seed = (episode["metadata"].get("irdp_sim") or {}).get("seed")
        return int(seed) if seed not in (None, "") else None
    m = re.search(r"_(\d+)(\.mcap|\.bag)?$", str(episode.get("source", "")))
    return int(m.group(1)) if m else None
