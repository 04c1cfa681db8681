"""Decoded ROS messages to numbers; which message types feed which stream.

Pure: works on any decoded object with attribute access (rosbags or mcap_ros2 objects, ROS 1
or ROS 2), never reads files. Units SI, time int64 ns, quaternions x,y,z,w.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

__all__ = [
    "StreamKind",
    "CAMERA_TYPES",
    "WRENCH_TYPES",
    "POSE_TYPES",
    "stream_kinds",
    "FIELDS_READ",
    "wrench_frame_is_base",
    "has_header",
    "stamp_ns",
    "frame_id",
    "wrench6",
    "pose7",
    "tf_transforms",
    "tf_lookup",
]

StreamKind = Literal["camera", "wrench", "pose"]

CAMERA_TYPES = frozenset({"sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image"})
FRANKA_STATE = "franka_msgs/msg/FrankaState"
WRENCH_TYPES = frozenset({"geometry_msgs/msg/WrenchStamped", FRANKA_STATE})
POSE_TYPES = frozenset(
    {"geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped", "tf2_msgs/msg/TFMessage", FRANKA_STATE}
)


_STAMP = ("header.stamp.sec", "header.stamp.nanosec", "header.frame_id")
_XYZ = ("x", "y", "z")
_XYZW = (*_XYZ, "w")
# The fields this module reads of each stream type, as dotted paths (a sequence's elements are
# looked into). A recording whose own definition of one of these types lacks one (a renamed
# `Header hdr`) cannot feed that stream: the readers refuse its topic with one line.
FIELDS_READ: dict[str, tuple[str, ...]] = {
    "sensor_msgs/msg/CompressedImage": (*_STAMP, "format", "data"),
    "sensor_msgs/msg/Image": (*_STAMP, "height", "width", "encoding", "step", "data"),
    "geometry_msgs/msg/WrenchStamped": (
        *_STAMP,
        *(f"wrench.{part}.{a}" for part in ("force", "torque") for a in _XYZ),
    ),
    "geometry_msgs/msg/PoseStamped": (
        *_STAMP,
        *(f"pose.position.{a}" for a in _XYZ),
        *(f"pose.orientation.{a}" for a in _XYZW),
    ),
    "geometry_msgs/msg/TransformStamped": (
        *_STAMP,
        "child_frame_id",
        *(f"transform.translation.{a}" for a in _XYZ),
        *(f"transform.rotation.{a}" for a in _XYZW),
    ),
    "tf2_msgs/msg/TFMessage": tuple(
        f"transforms.{path}" for path in (*_STAMP, "child_frame_id", "transform.translation.x", "transform.rotation.w")
    ),
    FRANKA_STATE: (*_STAMP, "O_F_ext_hat_K", "O_T_EE"),
}


def stream_kinds(msgtype: str) -> tuple[StreamKind, ...]:
    """The streams a message type can feed, e.g. ("wrench", "pose") for a FrankaState."""
    kinds: list[StreamKind] = []
    if msgtype in CAMERA_TYPES:
        kinds.append("camera")
    if msgtype in WRENCH_TYPES:
        kinds.append("wrench")
    if msgtype in POSE_TYPES:
        kinds.append("pose")
    return tuple(kinds)


def wrench_frame_is_base(msgtype: str) -> bool:
    """True where a message type's wrench is expressed in the robot base frame rather than the
    sensor/TCP frame. None of the supported types is: FrankaState is read from K_F_ext_hat_K,
    the estimate at the stiffness frame K and in its axes (`--wrench-frame world` for others)."""
    return False


def has_header(msg: Any) -> bool:
    return hasattr(msg, "header") and hasattr(msg.header, "stamp")


def stamp_ns(msg: Any) -> int:
    """Header stamp in int64 ns."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def frame_id(msg: Any) -> str:
    return str(msg.header.frame_id)


def wrench6(msg: Any) -> np.ndarray:
    """(6,) float64 Fx,Fy,Fz [N], Tx,Ty,Tz [N m] from a WrenchStamped, or a FrankaState's
    K_F_ext_hat_K: at and in the stiffness frame K (its O_F_ext_hat_K has the torque about the
    base origin, tau_O = R tau_K + p x F, which is no use at the TCP)."""
    w = getattr(msg, "wrench", None)
    if w is None:
        return np.asarray(msg.K_F_ext_hat_K, dtype=np.float64).reshape(6)
    f, t = w.force, w.torque
    return np.array((f.x, f.y, f.z, t.x, t.y, t.z), dtype=np.float64)


def _franka_pose(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    # O_T_EE is a column-major 4x4 homogeneous transform (base from end effector).
    from scipy.spatial.transform import Rotation  # here: importing scipy.spatial costs ~0.3 s

    m = np.asarray(msg.O_T_EE, dtype=np.float64).reshape(4, 4).T
    return m[:3, 3].copy(), Rotation.from_matrix(m[:3, :3]).as_quat()


def pose7(msg: Any) -> tuple[np.ndarray, np.ndarray]:
    """(pos3 [m], quat_xyzw) from a PoseStamped, TransformStamped or FrankaState."""
    pose = getattr(msg, "pose", None)
    if pose is not None:
        p, q = pose.position, pose.orientation
    elif hasattr(msg, "transform"):
        p, q = msg.transform.translation, msg.transform.rotation
    else:
        return _franka_pose(msg)
    return np.array((p.x, p.y, p.z), dtype=np.float64), np.array((q.x, q.y, q.z, q.w), dtype=np.float64)


def tf_transforms(msg: Any) -> list[tuple[str, str, int]]:
    """(frame_id, child_frame_id, stamp_ns) of every transform in a TFMessage."""
    return [(str(t.header.frame_id), str(t.child_frame_id), stamp_ns(t)) for t in msg.transforms]


def tf_lookup(msg: Any, child_frame_id: str, frame_id: str | None = None) -> Any | None:
    """The TransformStamped of `child_frame_id` (and parent `frame_id` if given) in a TFMessage, else None.

    Frame names are compared without a leading "/" (ROS 1 habit). Feed the result to `pose7`
    and `stamp_ns`.
    """
    child = child_frame_id.lstrip("/")
    parent = None if frame_id is None else frame_id.lstrip("/")
    for t in msg.transforms:
        if str(t.child_frame_id).lstrip("/") == child and (
            parent is None or str(t.header.frame_id).lstrip("/") == parent
        ):
            return t
    return None
