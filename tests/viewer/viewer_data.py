"""Datasets for the viewer tests, written with the real store: a helix that presses into a surface."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from irdp_data.compliance import StiffnessParams, adaptive_stiffness, virtual_target
from irdp_data.frames import wrench_world_to_tcp
from irdp_data.store import DatasetWriter

T0_S = 1_767_000_000.0  # an epoch-scale start: stamps must survive float64 seconds -> int64 ns


def helix_episode(
    n_steps: int, rate_hz: float = 10.0, image_hw: tuple[int, int] | None = (24, 32), seed: int = 0
) -> dict[str, np.ndarray]:
    """A helix descending 5 cm while the world force ramps 0 -> 8 N along -z+x (through f_min and f_max)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_steps) / rate_hz
    phase = np.linspace(0.0, 4.0 * np.pi, n_steps)
    pos = np.stack([0.4 + 0.05 * np.cos(phase), 0.05 * np.sin(phase), np.linspace(0.25, 0.20, n_steps)], axis=1)
    rot = Rotation.from_euler("xyz", np.stack([np.full(n_steps, np.pi), 0.2 * np.sin(phase), phase], axis=1))
    quat = rot.as_quat()
    ramp = np.linspace(0.0, 8.0, n_steps)
    direction = np.array([0.3, 0.0, 1.0]) / np.linalg.norm([0.3, 0.0, 1.0])
    wrench_world = np.zeros((n_steps, 6))
    wrench_world[:, :3] = ramp[:, None] * direction
    wrench_world[:, 3:] = 0.02 * ramp[:, None] * np.array([1.0, -0.5, 0.1])
    wrench_tcp = wrench_world_to_tcp(wrench_world, quat)
    params = StiffnessParams()
    k = adaptive_stiffness(wrench_world[:, :3], params)
    episode = {
        "timestamp": T0_S + t,
        "tcp_pos": pos.astype(np.float32),
        "tcp_quat": quat.astype(np.float32),
        "wrench_tcp": wrench_tcp.astype(np.float32),
        "wrench_world": wrench_world.astype(np.float32),
        "stiffness": k.astype(np.float32),
        "virtual_target": virtual_target(pos, wrench_world[:, :3], k).astype(np.float32),
    }
    if image_hw is not None:
        episode["camera0_rgb"] = rng.integers(0, 256, (n_steps, *image_hw, 3), dtype=np.uint8)
    return episode


def camera_like_frames(n: int, hw: tuple[int, int]) -> np.ndarray:
    """Smooth shading with a moving disc and an edge: what a camera sees, not noise (JPEG's worst case)."""
    h, w = hw
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    frames = np.empty((n, h, w, 3), np.uint8)
    for i in range(n):
        cx, cy = w * (0.3 + 0.4 * i / n), h * 0.5
        disc = (x - cx) ** 2 + (y - cy) ** 2 < (0.2 * h) ** 2
        base = np.stack([80 + 100 * x / w, 60 + 120 * y / h, np.full_like(x, 140.0)], axis=-1)
        base[disc] = (230, 120, 30)
        base[:, : w // 8] = 20  # a dark border column
        frames[i] = base.round().astype(np.uint8)
    return frames


def write_dataset(path: Path, episodes: list[dict[str, np.ndarray]], root_attrs: dict | None = None) -> Path:
    with DatasetWriter(path, root_attrs=root_attrs) as ds:
        for i, ep in enumerate(episodes):
            with ds.episode({"source": f"synthetic-{i}", "sha256": f"{i:064x}"}) as writer:
                writer.append(ep)
    return path


def viz(*argv: str) -> int:
    """`irdp-data viz ...` through the real dispatcher, with only the viz subcommand registered
    (so these tests do not depend on the other subcommands' modules)."""
    from irdp_data.cli_runner import run_cli

    return run_cli("irdp-data", "test", {"viz": "viewer.cli"}, ["viz", *argv])
