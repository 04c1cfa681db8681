"""Record scripted-teacher demonstrations as the files a real robot would give (one per episode).

Topics (header stamps = sim time + a fixed epoch, log times a few ms later, like a real recorder):
- /wrist_camera/image_raw/compressed  sensor_msgs/msg/CompressedImage, JPEG, 30 Hz, frame "wrist_camera"
- /ft_sensor/wrench                   geometry_msgs/msg/WrenchStamped, 500 Hz, TCP frame "tcp",
                                      the wrench the environment applies to the fingertip, noise + bias
- /tcp_pose                           geometry_msgs/msg/PoseStamped, 500 Hz, base frame "base"
- /tcp_pose_cmd                       geometry_msgs/msg/PoseStamped, 10 Hz, the commanded target
Metadata record "irdp_sim" (MCAP metadata; a JSON sidecar for bags): task, seed, randomized
parameters (JSON), success, reason, duration, rates, software versions.
"""

from __future__ import annotations

import json
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.images import encode_image
from irdp_data.writers import RecordingFormat, RecordingWriter

__all__ = [
    "EPOCH_NS",
    "TOPICS",
    "EpisodeSummary",
    "episode_path",
    "record_episode",
]

EPOCH_NS = 1_767_225_600 * 1_000_000_000  # 2026-01-01T00:00:00Z: sim time 0 of seed 0
SEED_SPACING_NS = 3600 * 1_000_000_000  # episodes of different seeds never overlap in time
TOPICS = {
    "image": "/wrist_camera/image_raw/compressed",
    "wrench": "/ft_sensor/wrench",
    "pose": "/tcp_pose",
    "cmd": "/tcp_pose_cmd",
}
# How much later than the header stamp each stream reaches the recorder (transport, encoding).
LOG_DELAY_NS = {"image": 8_000_000, "wrench": 2_000_000, "pose": 1_000_000, "cmd": 500_000}
CAMERA_RATE_HZ = 30.0
JPEG_QUALITY = 90


@dataclass(frozen=True)
class EpisodeSummary:
    path: str
    task: str
    seed: int
    success: bool
    reason: str
    duration_s: float
    max_force_n: float
    params: dict[str, float]


def episode_path(out_dir: str | Path, task: str, seed: int, fmt: RecordingFormat) -> Path:
    """`<out>/<task>_<seed>.mcap`, a ROS 2 bag directory without suffix, or `.bag` for ROS 1."""
    stem = f"{task}_{seed:05d}"
    suffix = {"mcap": ".mcap", "ros2": "", "ros1": ".bag"}[fmt]
    return Path(out_dir) / f"{stem}{suffix}"


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    import mujoco

    try:
        irdp_version = version("irdp")
    except PackageNotFoundError:
        irdp_version = "unknown"
    return {"irdp": irdp_version, "mujoco": mujoco.__version__, "numpy": np.__version__, "python": platform.python_version()}


class _Stream:
    """Buffers messages and writes them in log-time order, as a recorder receives them."""

    def __init__(self, writer: RecordingWriter, epoch_ns: int) -> None:
        self.writer, self.epoch_ns = writer, epoch_ns
        self.items: list[tuple[int, int, str, tuple[Any, ...]]] = []

    def add(self, kind: str, t_ns: int, *payload: Any) -> None:
        stamp = self.epoch_ns + int(t_ns)
        self.items.append((stamp + LOG_DELAY_NS[kind], len(self.items), kind, (stamp, *payload)))

    def flush(self, before_t_ns: int | None = None) -> None:
        """Write every buffered message logged before sim time `before_t_ns` (all when None)."""
        limit = None if before_t_ns is None else self.epoch_ns + before_t_ns
        self.items.sort(key=lambda it: (it[0], it[1]))
        n = len(self.items) if limit is None else sum(1 for it in self.items if it[0] < limit)
        w = self.writer
        for log_t, _, kind, payload in self.items[:n]:
            stamp = payload[0]
            if kind == "image":
                w.write_compressed_image(TOPICS["image"], stamp, log_t, payload[1], "jpeg", "wrist_camera")
            elif kind == "wrench":
                w.write_wrench(TOPICS["wrench"], stamp, log_t, payload[1], "tcp")
            else:
                w.write_pose(TOPICS[kind], stamp, log_t, payload[1], payload[2], "base")
        del self.items[:n]


def record_episode(env: Any, seed: int, path: str | Path, fmt: RecordingFormat = "mcap", overwrite: bool = False) -> EpisodeSummary:
    """Run the task's scripted teacher for one episode of `env` (camera at 30 Hz) and write it to `path`."""
    from pipelines.sim.env import SimEnv

    if not isinstance(env, SimEnv) or env.camera_rate_hz != CAMERA_RATE_HZ:
        raise ValueError(f"env: expected a SimEnv made with camera_rate_hz={CAMERA_RATE_HZ:g}, got {env!r}")
    obs = env.reset(seed)
    teacher = env.task.make_teacher(env)
    epoch_ns = EPOCH_NS + int(seed) * SEED_SPACING_NS
    max_force = 0.0
    with RecordingWriter(path, fmt=fmt, overwrite=overwrite) as writer:
        out = _Stream(writer, epoch_ns)
        out.add("image", 0, encode_image(obs.rgb, "jpeg", JPEG_QUALITY))
        out.add("pose", 0, obs.tcp_pos_m, obs.tcp_quat_xyzw)
        out.add("wrench", 0, obs.wrench_tcp[0])
        while True:
            t_cmd = env.t_ns
            pos, quat = teacher.act(obs)
            res = env.step(pos, quat)
            out.add("cmd", t_cmd, res.cmd_pos_m, res.cmd_quat_xyzw)
            for t_ns, rgb in res.frames:
                out.add("image", t_ns, encode_image(rgb, "jpeg", JPEG_QUALITY))
            for k in range(len(res.pose_t_ns)):
                out.add("pose", int(res.pose_t_ns[k]), res.pose_pos_m[k], res.pose_quat_xyzw[k])
                out.add("wrench", int(res.obs.wrench_t_ns[k]), res.obs.wrench_tcp[k])
            out.flush(before_t_ns=env.t_ns + min(LOG_DELAY_NS.values()))  # the next period logs later
            max_force = max(max_force, res.max_force_n)
            obs = res.obs
            if res.done:
                break
        out.flush()
        duration_s = env.t_ns / 1e9
        w, h = env.image_size
        writer.write_metadata("irdp_sim", {
            "task": env.task.name,
            "seed": str(seed),
            "success": "true" if res.success else "false",
            "reason": res.reason,
            "duration_s": f"{duration_s:.3f}",
            "max_force_n": f"{max_force:.3f}",
            "params": json.dumps(env.params, sort_keys=True),
            "image_size": f"{w}x{h}",
            "rates_hz": json.dumps({"camera": CAMERA_RATE_HZ, "wrench": 500.0, "pose": 500.0, "cmd": 10.0}),
            "epoch_ns": str(epoch_ns),
            "wrench_convention": "force the environment applies to the fingertip, TCP frame, torque about the TCP",
            "versions": json.dumps(_versions(), sort_keys=True),
        })  # fmt: skip
    return EpisodeSummary(str(path), env.task.name, int(seed), bool(res.success), res.reason, duration_s, max_force,
                          dict(env.params))  # fmt: skip
