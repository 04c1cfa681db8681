"""A rollout in the dataset's layout, and as a Rerun recording the viewer draws like a demonstration."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from irdp_data.compliance import StiffnessParams
from pipelines.evaluation.trial import Trial

__all__ = ["dataset_rows", "write_rerun"]


def dataset_rows(trial: Trial, stiffness: StiffnessParams | None = None) -> dict[str, np.ndarray]:
    """A rollout (run with keep_frames) in the dataset's layout, so the viewer draws it like a demonstration.

    `stiffness`: the training dataset's adaptive-stiffness parameters (its root attribute
    `stiffness_params`), so k_adp and the virtual target are the ones its demonstrations have;
    None: the ingest's defaults.
    """
    from irdp_data.compliance import adaptive_stiffness, virtual_target
    from irdp_data.frames import wrench_tcp_to_world

    pos, quat = trial.tcp_pos_m, trial.tcp_quat_xyzw
    w_world = wrench_tcp_to_world(trial.wrench_tcp, quat)
    k = adaptive_stiffness(w_world[:, :3], stiffness or StiffnessParams())
    return {
        "timestamp": trial.t_s,
        "camera0_rgb": np.stack(trial.frames),
        "tcp_pos": pos,
        "tcp_quat": quat,
        "wrench_tcp": trial.wrench_tcp,
        "wrench_world": w_world,
        "stiffness": k,
        "virtual_target": virtual_target(pos, w_world[:, :3], k),
    }


def write_rerun(trial: Trial, path: Path, recording_id: str, stiffness: StiffnessParams | None = None) -> Path:
    """The first rollout as a Rerun recording in the dataset layout (`viewer` draws it like a demo)."""
    from viewer.blueprint import dataset_blueprint
    from viewer.dataset_view import log_dataset_episode
    from viewer.session import record_to_file

    params = stiffness or StiffnessParams()
    rows = dataset_rows(trial, params)
    return record_to_file(
        path, recording_id, dataset_blueprint(True), lambda rec: log_dataset_episode(rec, rows, params)
    )
