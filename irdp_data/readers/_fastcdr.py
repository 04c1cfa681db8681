"""struct-based CDR parsers for the three high-rate types the ingest reads.

A 5-minute recording holds ~0.5 M wrench and pose messages; rosbags builds a message object
per message (~4 us each), these parsers unpack the few numbers the ingest needs straight from
the bytes (~1 us). They are bound to a connection only when its definition of the type (and of
every nested type) is the standard ROS 2 one, and they return None for anything unusual
(big-endian, odd lengths, a bad string): the caller then takes the generic deserializer, so
what is accepted, refused and returned is exactly what rosbags would give.

Parser outputs (t_ns is the header stamp):
  wrench: (t_ns, (fx, fy, fz, tx, ty, tz))
  pose:   (t_ns, (x, y, z), (qx, qy, qz, qw))
  image:  (t_ns, format str, data memoryview)   # CompressedImage
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["FastParser", "fast_parser", "bulk_floats", "STANDARD_KIND", "BULK_WIDTH"]

FastParser = Callable[[Any], Any]  # raw CDR bytes -> tuple, or None: use the generic path

# msgtype -> what the parser returns
STANDARD_KIND = {
    "geometry_msgs/msg/WrenchStamped": "wrench",
    "geometry_msgs/msg/PoseStamped": "pose",
    "sensor_msgs/msg/CompressedImage": "image",
}
_CDR_LE = b"\x00\x01"
_HEAD = struct.Struct("<iII")  # stamp.sec, stamp.nanosec, frame_id length (with its NUL)
_U32 = struct.Struct("<I")


# The standard ROS 2 definitions of those types and of what they nest, field by field. Loading
# rosbags' own ROS 2 store to compare against costs ~0.1 s per recording opened.
_F64 = "float64"
_STANDARD: dict[str, tuple[tuple[str, str], ...]] = {
    "builtin_interfaces/msg/Time": (("sec", "int32"), ("nanosec", "uint32")),
    "std_msgs/msg/Header": (("stamp", "builtin_interfaces/msg/Time"), ("frame_id", "string")),
    "geometry_msgs/msg/Vector3": (("x", _F64), ("y", _F64), ("z", _F64)),
    "geometry_msgs/msg/Wrench": (("force", "geometry_msgs/msg/Vector3"), ("torque", "geometry_msgs/msg/Vector3")),
    "geometry_msgs/msg/WrenchStamped": (("header", "std_msgs/msg/Header"), ("wrench", "geometry_msgs/msg/Wrench")),
    "geometry_msgs/msg/Point": (("x", _F64), ("y", _F64), ("z", _F64)),
    "geometry_msgs/msg/Quaternion": (("x", _F64), ("y", _F64), ("z", _F64), ("w", _F64)),
    "geometry_msgs/msg/Pose": (
        ("position", "geometry_msgs/msg/Point"),
        ("orientation", "geometry_msgs/msg/Quaternion"),
    ),
    "geometry_msgs/msg/PoseStamped": (("header", "std_msgs/msg/Header"), ("pose", "geometry_msgs/msg/Pose")),
    "sensor_msgs/msg/CompressedImage": (("header", "std_msgs/msg/Header"), ("format", "string"), ("data", "uint8[]")),
}


def _field_type(node: int, detail: Any) -> str:
    """A rosbags field definition in the spelling of _STANDARD ("?" for anything else)."""
    if node == 1 and detail[1] == 0:  # Nodetype.BASE, unbounded
        return str(detail[0])
    if node == 2:  # Nodetype.NAME
        return str(detail)
    if node == 4 and detail[1] == 0 and detail[0][0] == 1 and detail[0][1] == ("uint8", 0):  # SEQUENCE
        return "uint8[]"
    return "?"


def _is_standard(fielddefs: dict[str, Any], msgtype: str) -> bool:
    """Whether `msgtype` and every type it nests are defined exactly as in ROS 2."""
    todo, seen = [msgtype], set()
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        if name not in fielddefs or name not in _STANDARD:
            return False
        fields = tuple((f, _field_type(node, detail)) for f, (node, detail) in fielddefs[name][1])
        if fields != _STANDARD[name]:
            return False
        todo.extend(t for _, t in fields if "/" in t)
    return True


def _header(data: Any) -> tuple[int, int] | None:
    """(stamp ns, offset after frame_id) of a little-endian CDR message, or None."""
    if data[:2] != _CDR_LE:
        return None
    sec, nsec, n = _HEAD.unpack_from(data, 4)
    if n == 0:
        return None
    end = 16 + n
    str(data[16 : end - 1], "utf-8")  # rosbags refuses a frame_id that is not UTF-8: so do we
    return sec * 1_000_000_000 + nsec, end


def _floats(count: int, split: int | None = None) -> FastParser:
    """Header + `count` float64s (as one tuple, or two split at `split`); one precompiled struct
    per frame_id length (one per connection, in practice), so a message costs a single unpack."""
    layouts: dict[int, struct.Struct] = {}
    checked_ids: set[bytes] = set()  # frame_ids already found to be UTF-8

    def layout(n: int) -> struct.Struct:
        pad = -(12 + n) % 8  # doubles align to 8 from the end of the 4-byte encapsulation
        return struct.Struct(f"<2s2xiII{n - 1}s{1 + pad}x{count}d")

    def parse(data: Any) -> Any:
        try:
            (n,) = _U32.unpack_from(data, 12)
            st = layouts.get(n)
            if st is None:
                if n == 0 or n > 4096:
                    return None
                st = layouts[n] = layout(n)
            if not 0 <= len(data) - st.size <= 3:
                return None
            r = st.unpack_from(data)
            if r[0] != _CDR_LE:
                return None
            if r[4] not in checked_ids:
                str(r[4], "utf-8")  # rosbags refuses a frame_id that is not UTF-8: so do we
                if len(checked_ids) < 64:
                    checked_ids.add(r[4])
            if split is None:
                return r[1] * 1_000_000_000 + r[2], r[5:]
            return r[1] * 1_000_000_000 + r[2], r[5 : 5 + split], r[5 + split :]
        except (struct.error, UnicodeDecodeError, TypeError):
            return None

    return parse


BULK_WIDTH = {"wrench": 6, "pose": 7}  # float64s after the header, for bulk_floats
_bulk_dtypes: dict[tuple[int, int, int], np.dtype] = {}


def bulk_floats(datas: Sequence[Any], count: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Many messages of one header + `count` float64s layout (WrenchStamped, PoseStamped) at once:
    (stamps int64 ns (m,), values float64 (m, count)), exactly what `_floats` gives message by
    message. None unless every message has the same length, the same frame_id, and is one that
    `_floats` takes: the caller then goes message by message, as before."""
    if not datas:
        return None
    lengths = set(map(len, datas))
    if len(lengths) != 1:
        return None
    (size,) = lengths
    first = datas[0]
    if size < 16:
        return None
    (n,) = _U32.unpack_from(first, 12)
    if n == 0 or n > 4096:
        return None
    values_at = 16 + n + -(12 + n) % 8
    if not 0 <= size - (values_at + 8 * count) <= 3:
        return None
    key = (size, values_at, count)
    dtype = _bulk_dtypes.get(key)
    if dtype is None:
        dtype = _bulk_dtypes[key] = np.dtype(
            {
                "names": ["head", "sec", "nsec", "n", "values"],
                "formats": ["<u2", "<i4", "<u4", "<u4", ("<f8", (count,))],
                "offsets": [0, 4, 8, 12, values_at],
                "itemsize": size,
            }
        )
    raw = b"".join(datas)
    rec = np.frombuffer(raw, dtype)
    if not (np.all(rec["head"] == 0x0100) and np.all(rec["n"] == n)):  # b"\x00\x01": little-endian CDR
        return None
    frame_ids = np.frombuffer(raw, np.uint8).reshape(len(datas), size)[:, 16 : 15 + n]
    if not np.array_equal(frame_ids, np.broadcast_to(frame_ids[0], frame_ids.shape)):
        return None
    try:
        str(bytes(frame_ids[0]), "utf-8")  # rosbags refuses a frame_id that is not UTF-8: so do we
    except UnicodeDecodeError:
        return None
    t_ns = rec["sec"].astype(np.int64) * 1_000_000_000 + rec["nsec"].astype(np.int64)
    return t_ns, np.array(rec["values"], np.float64)


def _parse_wrench() -> FastParser:
    return _floats(6)


def _parse_pose() -> FastParser:
    return _floats(7, split=3)


def _parse_image(data: Any) -> Any:
    try:
        head = _header(data)
        if head is None:
            return None
        t_ns, off = head
        off += -(off - 4) % 4
        (n,) = _U32.unpack_from(data, off)
        if n == 0:
            return None
        fmt_end = off + 4 + n
        fmt = str(data[off + 4 : fmt_end - 1], "utf-8")
        off = fmt_end + (-(fmt_end - 4) % 4)
        (size,) = _U32.unpack_from(data, off)
        end = off + 4 + size
        if not 0 <= len(data) - end <= 3:
            return None
        return t_ns, fmt, memoryview(data)[off + 4 : end]
    except (struct.error, UnicodeDecodeError, TypeError):
        return None


def fast_parser(fielddefs: dict[str, Any], msgtype: str) -> FastParser | None:
    """The parser for a ROS 2 CDR connection of `msgtype` whose typestore has `fielddefs`, or None."""
    kind = STANDARD_KIND.get(msgtype)
    if kind is None or not _is_standard(fielddefs, msgtype):
        return None
    if kind == "wrench":
        return _parse_wrench()
    if kind == "pose":
        return _parse_pose()
    return _parse_image
