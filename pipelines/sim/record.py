"""Record scripted-teacher demonstrations as the files a real robot would give (one per episode).

Topics (header stamps = sim time + a fixed epoch, log times a few ms later, like a real recorder):
- /wrist_camera/image_raw/compressed  sensor_msgs/msg/CompressedImage, JPEG, 30 Hz, frame "wrist_camera_optical"
- /wrist_camera/camera_info           sensor_msgs/msg/CameraInfo, with every frame (same stamp): K from
                                      MuJoCo's fovy and the image size (`scene.camera_matrix`), plumb_bob zeros
- /ft_sensor/wrench                   geometry_msgs/msg/WrenchStamped, 500 Hz, TCP frame "tcp",
                                      the wrench the environment applies to the fingertip, noise + bias;
                                      with a `SimSensor` (irdp-sim record --sensor-*), what an
                                      uncompensated sensor reads in frame "ft_sensor" (docs/sensor.md)
- /tcp_pose                           geometry_msgs/msg/PoseStamped, 500 Hz, base frame "base"
- /tcp_pose_cmd                       geometry_msgs/msg/PoseStamped, 10 Hz, the commanded target
- /tf                                 tf2_msgs/msg/TFMessage, 500 Hz (the /tcp_pose stamps): base -> flange,
                                      as a robot driver publishes its last link
- /tf_static                          tf2_msgs/msg/TFMessage, once at the start: flange -> tcp (the tool),
                                      tcp -> ft_sensor, tcp -> wrist_camera_optical (`static_transforms`)
Frames, all read from the MuJoCo model: "base" is the world; "tcp" the mocap body (the fingertip's
rest point, +z out of the tool); "flange" the arm-side face of the flange geom and "ft_sensor" the
centre of the sensor geom, both with the tcp's axes; "wrist_camera_optical" the MuJoCo camera
turned into ROS's optical convention (x right, y down, z forward; MuJoCo cameras look along -z
with y up, a half turn about x).
Metadata record "irdp_sim" (MCAP metadata; a JSON sidecar for bags): task, variant (hard only),
seed, randomized parameters (JSON), success, reason, duration, rates, software versions.
"""

from __future__ import annotations

import json
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.frames import compose_poses, invert_pose
from irdp_data.images import encode_image
from irdp_data.writers import RecordingFormat, RecordingWriter
from pipelines.sim.scene import camera_matrix
from pipelines.sim.sensor import SimSensor, TareTeacher

__all__ = [
    "EPOCH_NS",
    "TOPICS",
    "FRAMES",
    "EpisodeSummary",
    "episode_path",
    "record_episode",
    "static_transforms",
]

EPOCH_NS = 1_767_225_600 * 1_000_000_000  # 2026-01-01T00:00:00Z: sim time 0 of seed 0
SEED_SPACING_NS = 3600 * 1_000_000_000  # episodes of seeds under SEED_SLOTS apart never overlap in time
SEED_SLOTS = 100_000  # epochs repeat after this many seeds: stamps stay below 2**31 s (ROS 2's int32 sec)
TOPICS = {
    "image": "/wrist_camera/image_raw/compressed",
    "wrench": "/ft_sensor/wrench",
    "pose": "/tcp_pose",
    "cmd": "/tcp_pose_cmd",
    "camera_info": "/wrist_camera/camera_info",
    "tf": "/tf",
    "tf_static": "/tf_static",
}
FRAMES = {"base": "base", "flange": "flange", "tcp": "tcp", "ft": "ft_sensor", "camera": "wrist_camera_optical"}
# How much later than the header stamp each stream reaches the recorder (transport, encoding).
LOG_DELAY_NS = {
    "image": 8_000_000,
    "camera_info": 8_000_000,
    "wrench": 2_000_000,
    "pose": 1_000_000,
    "tf": 1_000_000,
    "tf_static": 1_000_000,
    "cmd": 500_000,
}
_HALF_TURN_X_XYZW = (1.0, 0.0, 0.0, 0.0)  # MuJoCo camera frame -> ROS optical frame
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


def static_transforms(model: Any, sensor: SimSensor | None = None) -> list[tuple[np.ndarray, np.ndarray, str, str]]:
    """(pos [m], quat xyzw, parent, child) of the fixed frames of the tool, read from the MuJoCo
    model; the F/T sensor where `sensor` says it is, if given."""
    tcp = model.body("tcp").id
    flange, sensor_geom, cam = model.geom("flange"), model.geom("sensor"), model.camera("wrist")
    for what, body in (
        ("flange geom", flange.bodyid[0]),
        ("sensor geom", sensor_geom.bodyid[0]),
        ("wrist camera", cam.bodyid[0]),
    ):
        if body != tcp:
            raise ValueError(f"{what}: expected on the tcp body, got body {body}")
    axes = np.array([0.0, 0.0, 0.0, 1.0])
    flange_pos = flange.pos - np.array([0.0, 0.0, flange.size[1]])  # the face towards the arm (tool -z)
    tcp_in_flange = 0.0 - flange_pos  # the flange has the tcp's axes (0.0 - : no -0.0 entries)
    cam_quat = compose_poses(np.zeros(3), np.roll(cam.quat, -1), np.zeros(3), np.array(_HALF_TURN_X_XYZW))[1]
    f = FRAMES
    ft = (sensor_geom.pos.copy(), axes, f["tcp"], f["ft"])
    if sensor is not None:
        ft = (*sensor.sensor_in_tcp(), f["tcp"], sensor.frame)
    return [
        (tcp_in_flange, axes, f["flange"], f["tcp"]),
        ft,
        (cam.pos.copy(), cam_quat, f["tcp"], f["camera"]),
    ]


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    import mujoco

    try:
        irdp_version = version("irdp")
    except PackageNotFoundError:
        irdp_version = "unknown"
    return {
        "irdp": irdp_version,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def _metadata(
    env: Any, seed: int, res: Any, max_force: float, epoch_ns: int, sensor: SimSensor | None, tare: bool
) -> dict[str, str]:
    """The "irdp_sim" metadata record of one episode."""
    w, h = env.image_size
    convention = "force the environment applies to the fingertip, TCP frame, torque about the TCP"
    if sensor is not None:
        convention = "an uncompensated sensor: that wrench moved to the sensor frame, plus tool weight and bias"
    # A nominal recording's record has no variant key (it reads as it always did).
    variant = {} if env.task.variant == "nominal" else {"variant": env.task.variant}
    return {
        "task": env.task.name,
        **variant,
        "seed": str(seed),
        "success": "true" if res.success else "false",
        "reason": res.reason,
        "duration_s": f"{env.t_ns / 1e9:.3f}",
        "max_force_n": f"{max_force:.3f}",
        "params": json.dumps(env.params, sort_keys=True),
        "image_size": f"{w}x{h}",
        "rates_hz": json.dumps({"camera": CAMERA_RATE_HZ, "wrench": 500.0, "pose": 500.0, "cmd": 10.0}),
        "epoch_ns": str(epoch_ns),
        "wrench_convention": convention,
        **({} if sensor is None else {"sensor": json.dumps(sensor.truth())}),
        **({"routine": "tare"} if tare else {}),
        "versions": json.dumps(_versions(), sort_keys=True),
    }


class _Stream:
    """Buffers messages and writes them in log-time order, as a recorder receives them."""

    def __init__(self, writer: RecordingWriter, epoch_ns: int, wrench_frame: str = FRAMES["tcp"]) -> None:
        self.writer, self.epoch_ns, self.wrench_frame = writer, epoch_ns, wrench_frame
        self.items: list[tuple[int, int, str, tuple[Any, ...]]] = []

    def add(self, kind: str, t_ns: int, *payload: Any) -> None:
        stamp = self.epoch_ns + int(t_ns)
        self.items.append((stamp + LOG_DELAY_NS[kind], len(self.items), kind, (stamp, *payload)))

    def add_wrenches(self, t_ns: np.ndarray, w: np.ndarray, quat: np.ndarray, sensor: SimSensor | None) -> None:
        """Wrench samples (clean, TCP frame) as the sensor reports them; they share the pose stamps."""
        values = w if sensor is None else sensor.reading(w, quat)
        for k in range(len(t_ns)):
            self.add("wrench", int(t_ns[k]), values[k])

    def flush(self, before_t_ns: int | None = None) -> None:
        """Write every buffered message logged before sim time `before_t_ns` (all when None)."""
        limit = None if before_t_ns is None else self.epoch_ns + before_t_ns
        self.items.sort(key=lambda it: (it[0], it[1]))
        n = len(self.items) if limit is None else sum(1 for it in self.items if it[0] < limit)
        w = self.writer
        for log_t, _, kind, payload in self.items[:n]:
            stamp = payload[0]
            if kind == "image":
                w.write_compressed_image(TOPICS["image"], stamp, log_t, payload[1], "jpeg", FRAMES["camera"])
            elif kind == "camera_info":
                w.write_camera_info(TOPICS["camera_info"], stamp, log_t, payload[1], payload[2], FRAMES["camera"])
            elif kind in ("tf", "tf_static"):
                w.write_tf(stamp, log_t, payload[1], topic=TOPICS[kind])
            elif kind == "wrench":
                w.write_wrench(TOPICS["wrench"], stamp, log_t, payload[1], self.wrench_frame)
            else:
                w.write_pose(TOPICS[kind], stamp, log_t, payload[1], payload[2], FRAMES["base"])
        del self.items[:n]


def record_episode(
    env: Any,
    seed: int,
    path: str | Path,
    fmt: RecordingFormat = "mcap",
    overwrite: bool = False,
    sensor: SimSensor | None = None,
    tare: bool = False,
) -> EpisodeSummary:
    """Run the task's scripted teacher for one episode of `env` (camera at 30 Hz) and write it to
    `path`; with `sensor` the wrench is what that uncompensated sensor reads, in its frame; with
    `tare` the calibration routine is recorded instead of the demonstration."""
    from pipelines.sim.env import SimEnv

    if not isinstance(env, SimEnv) or env.camera_rate_hz != CAMERA_RATE_HZ:
        raise ValueError(f"env: expected a SimEnv made with camera_rate_hz={CAMERA_RATE_HZ:g}, got {env!r}")
    obs = env.reset(seed)
    teacher = TareTeacher(obs.tcp_pos_m, obs.tcp_quat_xyzw) if tare else env.task.make_teacher(env)
    epoch_ns = EPOCH_NS + int(seed) % SEED_SLOTS * SEED_SPACING_NS
    max_force = 0.0
    statics = static_transforms(env.model, sensor)
    flange_in_tcp = invert_pose(*statics[0][:2])  # statics[0]: flange -> tcp
    k_px = camera_matrix(float(env.model.camera("wrist").fovy[0]), env.image_size)
    with RecordingWriter(path, fmt=fmt, overwrite=overwrite) as writer:
        out = _Stream(writer, epoch_ns, FRAMES["tcp"] if sensor is None else sensor.frame)

        def image(t_ns: int, rgb: np.ndarray) -> None:
            out.add("image", t_ns, encode_image(rgb, "jpeg", JPEG_QUALITY))
            out.add("camera_info", t_ns, env.image_size, k_px)

        def poses(t_ns: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> None:
            flange_pos, flange_quat = compose_poses(pos, quat, *flange_in_tcp)  # (n,) poses with one offset
            for k in range(len(t_ns)):
                out.add("pose", int(t_ns[k]), pos[k], quat[k])
                out.add("tf", int(t_ns[k]), [(flange_pos[k], flange_quat[k], FRAMES["base"], FRAMES["flange"])])

        out.add("tf_static", 0, statics)
        image(0, obs.rgb)
        poses(np.zeros(1, np.int64), obs.tcp_pos_m[None], obs.tcp_quat_xyzw[None])
        out.add_wrenches(np.zeros(1, np.int64), obs.wrench_tcp, obs.tcp_quat_xyzw[None], sensor)
        while True:
            t_cmd = env.t_ns
            pos, quat = teacher.act(obs)
            res = env.step(pos, quat)
            out.add("cmd", t_cmd, res.cmd_pos_m, res.cmd_quat_xyzw)
            for t_ns, rgb in res.frames:
                image(t_ns, rgb)
            poses(res.pose_t_ns, res.pose_pos_m, res.pose_quat_xyzw)
            out.add_wrenches(res.obs.wrench_t_ns, res.obs.wrench_tcp, res.pose_quat_xyzw, sensor)
            out.flush(before_t_ns=env.t_ns + min(LOG_DELAY_NS.values()))  # the next period logs later
            max_force = max(max_force, res.max_force_n)
            obs = res.obs
            if res.done or (tare and teacher.finished):
                break
        out.flush()
        duration_s = env.t_ns / 1e9
        writer.write_metadata("irdp_sim", _metadata(env, seed, res, max_force, epoch_ns, sensor, tare))
    return EpisodeSummary(
        str(path), env.task.name, int(seed), bool(res.success), res.reason, duration_s, max_force, dict(env.params)
    )
