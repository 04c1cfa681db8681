"""Small analytic irdp datasets written with the real `DatasetWriter` (used by tests and benchmarks).

Each episode: the TCP circles above a table, dips into contact half-way (the wrench rises to
~6 N along +z), yaws a little; the image shows a square that follows the TCP and brightens with
the force, so vision and force both carry the signal the actions depend on.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from irdp_data.compliance import adaptive_stiffness, virtual_target
from irdp_data.frames import wrench_tcp_to_world
from irdp_data.store import DatasetWriter

__all__ = ["synthetic_episode", "write_synthetic_dataset"]


def synthetic_episode(n_steps: int, seed: int, image_hw: tuple[int, int] = (96, 96)) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n_steps) / 10.0
    phase = rng.uniform(0, 2 * np.pi)
    w = 2 * np.pi / (n_steps / 10.0)
    contact = 1.0 / (1.0 + np.exp(-(t - t[-1] / 2) * 4.0))
    pos = np.stack([0.4 + 0.05 * np.sin(w * t + phase), 0.05 * np.cos(w * t + phase), 0.12 - 0.03 * contact], axis=1)
    yaw = 0.3 * np.sin(w * t + phase)
    quat = Rotation.from_euler("xyz", np.stack([np.pi + 0 * yaw, 0 * yaw, yaw], axis=1)).as_quat()
    force_world = np.zeros((n_steps, 6))
    force_world[:, 2] = 6.0 * contact + 0.05 * rng.standard_normal(n_steps)
    force_world[:, 0] = 0.5 * contact * np.sin(w * t)
    wrench_tcp = wrench_tcp_to_world(force_world, Rotation.from_quat(quat).inv().as_quat())  # world -> TCP
    wrench_world = wrench_tcp_to_world(wrench_tcp, quat)
    k = adaptive_stiffness(wrench_world[:, :3])
    vt = virtual_target(pos, wrench_world[:, :3], k)
    h, wd = image_hw
    img = np.full((n_steps, h, wd, 3), 40, np.uint8)
    for i in range(n_steps):
        cy = int((pos[i, 1] + 0.05) / 0.1 * (h - 16)) + 8
        cx = int((pos[i, 0] - 0.35) / 0.1 * (wd - 16)) + 8
        img[i, cy - 6 : cy + 6, cx - 6 : cx + 6] = (200, int(40 + 30 * force_world[i, 2]), 60)
    return {
        "timestamp": 1.7e9 + t,
        "camera0_rgb": img,
        "tcp_pos": pos.astype(np.float32),
        "tcp_quat": quat.astype(np.float32),
        "wrench_tcp": wrench_tcp.astype(np.float32),
        "wrench_world": wrench_world.astype(np.float32),
        "stiffness": k.astype(np.float32),
        "virtual_target": vt.astype(np.float32),
    }


def write_synthetic_dataset(
    path: str | Path, n_episodes: int = 4, n_steps: int = 40, image_hw: tuple[int, int] = (96, 96), seed: int = 0
) -> Path:
    path = Path(path)
    with DatasetWriter(path) as ds:
        for e in range(n_episodes):
            with ds.episode({"source": f"synthetic-{seed}-{e}", "sha256": f"{seed:08d}{e:08d}"}) as ep:
                ep.append(synthetic_episode(n_steps + (e % 3), seed * 1000 + e, image_hw))
    return path


def train_argv(data: Path, out: Path, tiny: dict, *extra: str) -> list[str]:
    """irdp-train's arguments for a test run: the data, the run folder and `tiny`'s overrides as --set."""
    args = ["--data", str(data), "--out", str(out), "--no-progress"]
    for section, values in tiny.items():
        for key, value in values.items():
            args += ["--set", f"{section}.{key}={json.dumps(value)}"]
    return args + list(extra)
