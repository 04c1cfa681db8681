"""TF in a recording: the TCP pose from /tf (the chain of transforms from the world (root) frame
down to the TCP), and where the wrench sensor sits relative to the TCP."""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np

from irdp_data.errors import ConfigError, MissingStreamError
from irdp_data.ft_calibration import Correction, Mount, mount_from_offset
from irdp_data.ingest.streams import TF_MSGTYPE, StreamChoice
from irdp_data.ingest_config import IngestConfig
from irdp_data.readers.base import Recording

__all__ = ["TfChain", "SensorFrames", "sensor_mount", "recording_correction"]


class TfChain:
    """Pose of one frame from /tf: the chain of transforms from `root` down to `child`.

    Keeps the newest transform of every edge and, whenever an edge changes and the chain reaches
    `root`, composes root <- ... <- child; the stamp is the newest stamp on the chain.
    """

    def __init__(self, child: str, root: str, static_topic: str | None) -> None:
        self.child = child.lstrip("/")
        self.root = root.lstrip("/")
        self.static_topic = static_topic
        self.edges: dict[str, tuple[str, int, np.ndarray, np.ndarray]] = {}  # child -> (parent, stamp, pos, quat)
        self.last_ns: int | None = None

    @classmethod
    def for_recording(cls, rec: Recording, choice: StreamChoice, cfg: IngestConfig) -> TfChain | None:
        """The chain for a /tf pose stream; without pose_parent_frame, the root is found by a first
        pass over the TF topics alone (small next to images)."""
        if choice.msgtypes.get("pose") != TF_MSGTYPE:
            return None
        topic = choice.topics["pose"]
        static = "/tf_static" if topic == "/tf" and any(t.name == "/tf_static" for t in rec.topics) else None
        child = (cfg.pose_child_frame or "").lstrip("/")
        root = cfg.pose_parent_frame
        if root is None:
            root = _tree_root(rec, [t for t in (topic, static) if t], child, topic)
        return cls(child, root, static)

    def update(self, msg: Any, m: ModuleType, static: bool = False) -> tuple[int, list[float], list[float]] | None:
        """Take a TFMessage's transforms (`m`: irdp_data.messages); the child's pose (stamp_ns, pos, quat) when it changed."""
        from irdp_data.frames import compose_poses

        touched = False
        for tr in msg.transforms:
            child = str(tr.child_frame_id).lstrip("/")
            pos, quat = m.pose7(tr)
            stamp = -1 if static else m.stamp_ns(tr)  # static edges never set the stamp
            self.edges[child] = (str(tr.header.frame_id).lstrip("/"), stamp, pos, quat)
            touched = True
        if not touched or self.child not in self.edges:
            return None
        frame, stamp_ns = self.child, -1
        pos, quat = np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])
        seen = set()
        while frame != self.root and frame in self.edges and frame not in seen:
            seen.add(frame)
            parent, stamp, p, q = self.edges[frame]
            pos, quat = compose_poses(p, q, pos, quat)
            stamp_ns = max(stamp_ns, stamp)
            frame = parent
        if frame != self.root or stamp_ns < 0 or stamp_ns == self.last_ns:
            return None  # the chain is not complete yet, or nothing on it changed
        self.last_ns = stamp_ns
        return stamp_ns, pos.tolist(), quat.tolist()


def _tree_root(rec: Recording, tf_topics: list[str], child: str, topic: str) -> str:
    """The root of the TF tree above `child`, from one pass over the TF topics."""
    parents: dict[str, str] = {}
    for raw in rec.messages(tf_topics):
        for tr in raw.msg.transforms:
            parents[str(tr.child_frame_id).lstrip("/")] = str(tr.header.frame_id).lstrip("/")
    if child not in parents:
        raise MissingStreamError(f"no transform with child frame {child!r}", file=str(rec.path), topic=topic)
    root, seen = child, set()
    while root in parents and root not in seen:
        seen.add(root)
        root = parents[root]
    return root


# --------------------------------------------------------------------------------------------
# The sensor -> TCP transform


class SensorFrames:
    """The wrench's frame and the TCP's, as the recording names them (empty when it does not)."""

    def __init__(self, wrench_frame_id: str, tcp_frame: str) -> None:
        self.wrench = wrench_frame_id.lstrip("/")
        self.tcp = tcp_frame.lstrip("/")

    @classmethod
    def of(cls, rec: Recording, choice: StreamChoice, cfg: IngestConfig) -> tuple[SensorFrames, Any]:
        """From the first wrench and pose messages; also the first wrench message (FrankaState's EE_T_K)."""
        first = next(iter(rec.messages([choice.topics["wrench"]])), None)
        msg = None if first is None else first.msg
        header = getattr(msg, "header", None)
        wrench_frame = str(getattr(header, "frame_id", "") or "")
        tcp = cfg.tcp_frame or cfg.pose_child_frame or ""
        if not tcp and choice.msgtypes.get("pose") == "geometry_msgs/msg/TransformStamped":
            pose = next(iter(rec.messages([choice.topics["pose"]])), None)
            tcp = "" if pose is None else str(pose.msg.child_frame_id)
        return cls(wrench_frame, tcp), msg


def sensor_mount(rec: Recording, choice: StreamChoice, cfg: IngestConfig) -> tuple[Mount, SensorFrames, list[str]]:
    """The TCP pose in the sensor frame: --sensor-offset, else FrankaState's EE_T_K, else TF
    between the wrench's frame_id and the TCP's frame; with a warning where none is known but
    the frames differ (the torque then stays about the sensor's origin)."""
    frames, first = SensorFrames.of(rec, choice, cfg)
    if cfg.sensor_offset is not None:
        return mount_from_offset(cfg.sensor_offset), frames, []
    if first is not None and hasattr(first, "EE_T_K"):
        return _franka_mount(np.asarray(first.EE_T_K, np.float64)), frames, []
    if not frames.wrench or frames.wrench == frames.tcp or (not frames.tcp and _names_tcp(frames.wrench)):
        return Mount(), frames, []
    if frames.tcp:
        found = _rigid_transform(rec, frames.wrench, frames.tcp)
        if found is not None:
            return (
                Mount(tuple(found[0].tolist()), tuple(found[1].tolist()), f"tf {frames.wrench} -> {frames.tcp}"),
                frames,
                [],
            )
        why = f"no fixed TF path from it to the TCP's frame {frames.tcp!r}"
    else:
        why = "the pose stream names no TCP frame (give it with --tcp-frame)"
    return (
        Mount(),
        frames,
        [
            f"the wrench is in frame {frames.wrench!r} and {why}: its torque is stored about that frame's origin, "
            "not the TCP; give --sensor-offset X,Y,Z[,QX,QY,QZ,QW] (the TCP in the sensor frame) if they differ"
        ],
    )


def _names_tcp(frame: str) -> bool:
    """A frame named "tcp" (or "..._tcp") is taken to be the TCP where the pose names none."""
    return frame.rsplit("/", 1)[-1].lower().endswith("tcp")


def _franka_mount(ee_t_k: np.ndarray) -> Mount:
    """K_F_ext_hat_K is at the stiffness frame K; the TCP is the end effector, EE_T_K^-1 in K."""
    from scipy.spatial.transform import Rotation

    from irdp_data.frames import invert_pose

    m = ee_t_k.reshape(4, 4).T  # column major
    if np.allclose(m, np.eye(4)):
        return Mount()
    pos, quat = invert_pose(m[:3, 3], Rotation.from_matrix(m[:3, :3]).as_quat())
    return Mount(tuple(pos.tolist()), tuple(quat.tolist()), "EE_T_K")


def _rigid_transform(rec: Recording, frame_a: str, frame_b: str) -> tuple[np.ndarray, np.ndarray] | None:
    """T_ab (frame b in frame a) from the TF topics, where every edge between them never changes."""
    from irdp_data.frames import compose_poses, invert_pose

    tf_topics = [t.name for t in rec.topics if t.msgtype == TF_MSGTYPE and t.count > 0]
    if not tf_topics:
        return None
    edges: dict[str, tuple[str, np.ndarray, np.ndarray, bool]] = {}  # child -> (parent, pos, quat, fixed)
    for raw in rec.messages(tf_topics):
        for tr in raw.msg.transforms:
            child, parent = str(tr.child_frame_id).lstrip("/"), str(tr.header.frame_id).lstrip("/")
            p, q = tr.transform.translation, tr.transform.rotation
            pos, quat = np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])
            old = edges.get(child)
            fixed = old is None or (
                old[0] == parent and old[3] and np.allclose(old[1], pos) and np.allclose(old[2], quat)
            )
            edges[child] = (parent, pos, quat, fixed)

    def to_root(frame: str) -> list[str]:
        chain, seen = [frame], {frame}
        while chain[-1] in edges and edges[chain[-1]][0] not in seen:
            chain.append(edges[chain[-1]][0])
            seen.add(chain[-1])
        return chain

    up_a, up_b = to_root(frame_a), to_root(frame_b)
    common = next((f for f in up_a if f in up_b), None)
    if common is None:
        return None
    poses = []  # T_common_b, then T_common_a
    for chain in (up_b, up_a):
        pos, quat = np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])
        for frame in chain[: chain.index(common)]:
            parent, p, q, fixed = edges[frame]
            if not fixed:
                return None
            pos, quat = compose_poses(p, q, pos, quat)
        poses.append((pos, quat))
    (p_cb, q_cb), (p_ca, q_ca) = poses
    return compose_poses(*invert_pose(p_ca, q_ca), p_cb, q_cb)


def recording_correction(
    rec: Recording, choice: StreamChoice, cfg: IngestConfig, wrench_frame: str
) -> tuple[Correction, SensorFrames, list[str]]:
    """The sensor's correction for one recording (its calibration and where it sits), what the
    ingest and a replay both apply; with the frames it found and what is unknown about them."""
    file = str(rec.path)
    mount, frames, notes = sensor_mount(rec, choice, cfg)
    if wrench_frame != "tcp" and (not mount.is_identity or cfg.ft_calibration is not None or cfg.wrench_bias):
        raise ConfigError(
            f"{file}: --ft-calibration, --wrench-bias and a sensor -> TCP transform need a wrench in the sensor "
            f"frame, got wrench_frame={wrench_frame}"
        )
    return Correction(cfg.ft_calibration, mount), frames, notes
