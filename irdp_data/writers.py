"""Writing recordings: bare MCAP (ROS 2 CDR), ROS 2 bag directories, ROS 1 bags.

The only way the project writes recordings (simulator output, test fixtures, benchmarks).
Messages are built and serialized with rosbags' typestores (ROS 2 Humble / ROS 1 Noetic
definitions, so the embedded schemas are complete); bytes go to `mcap`'s writer for a bare
`.mcap` and to rosbags' writers for bags.

Hot path (the simulator logs wrench and pose at 500 Hz-1 kHz): WrenchStamped, PoseStamped,
TransformStamped and CompressedImage have a fixed layout, so `write_wrench` / `write_pose` /
`write_transform` / `write_compressed_image` pack them with one precompiled `struct` per
(type, frame ids) instead of building rosbags message objects; the bytes are exactly what
rosbags would serialize (tests/data/test_writers_fastpath.py), and any input the packer does
not take (odd types or lengths, out-of-range stamps) goes the rosbags way, errors included.

A recording is written under a hidden temporary folder beside the target and moved into place
on a clean close, so nobody ever reads a half-written file; on an exception the partial output
is removed.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from irdp_data.readers.sidecars import read_sidecars, sidecar_path

__all__ = ["RecordingWriter", "RecordingFormat", "sidecar_path"]

RecordingFormat = Literal["mcap", "ros2", "ros1"]

# ROS 1 Noetic's store lacks tf2_msgs; its definition is one line.
_ROS1_TFMESSAGE = ("tf2_msgs/msg/TFMessage", "geometry_msgs/TransformStamped[] transforms\n")

_IMAGE_CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1}


def _qos(depth: int, latched: bool = False) -> Qos:
    """A plain reliable/volatile QoS (transient-local when `latched`, as tf2's static broadcaster
    offers /tf_static); the depth tells publishers of one topic apart."""
    zero = QosTime(0, 0)
    durability = QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE
    return Qos(
        QosHistory.KEEP_LAST,
        depth,
        QosReliability.RELIABLE,
        durability,
        zero,
        zero,
        QosLiveliness.AUTOMATIC,
        zero,
        False,
    )


_SECONDS_RANGE = (-(2**31), 2**31)  # a stamp's seconds: int32 in builtin_interfaces/Time (rosbags' ROS 1 too)
_CDR_LE_HEADER = b"\x00\x01\x00\x00"  # CDR encapsulation: plain CDR, little-endian


@lru_cache(maxsize=1024)
def _fixed_layout(
    ros1: bool, strings: tuple[str, ...], tail: Literal["d", "bytes"], n: int = 0
) -> tuple[struct.Struct, bytes]:
    """A Struct for `Header` + `strings` (frame_id first) + `n` float64 or a uint8[] length.

    The Struct takes (encapsulation header | ROS 1 seq, sec, nanosec, the constant middle bytes
    it returns, then the n floats or the byte count). The middle bytes are the strings with their
    length prefixes, and for CDR their NUL terminators and the zero padding that aligns each
    field to its size, counted from just after the 4-byte encapsulation header.
    """
    middle = bytearray()
    offset = 8  # after the stamp (int32 sec, uint32 nanosec; ROS 1 counts no alignment)
    for text in strings:
        raw = text.encode()
        if ros1:
            middle += struct.pack("<I", len(raw)) + raw
        else:
            middle += bytes(-offset % 4) + struct.pack("<I", len(raw) + 1) + raw + b"\0"
            offset = 8 + len(middle)
    if not ros1:
        middle += bytes(-offset % (8 if tail == "d" else 4))
    head = "<IiI" if ros1 else "<4siI"
    body = f"{n}d" if tail == "d" else "I"
    return struct.Struct(f"{head}{len(middle)}s{body}"), bytes(middle)


def _floats(values: Any, n: int) -> list[float] | tuple[float, ...] | None:
    """`values` as a plain list/tuple of exactly n entries, or None (the rosbags path decides then)."""
    kind = type(values)
    if kind is np.ndarray:
        return values.tolist() if values.shape == (n,) else None
    if (kind is list or kind is tuple) and len(values) == n:
        return values
    return None


def _pose7(pos3: Any, quat_xyzw: Any) -> tuple[float, ...] | None:
    """Position then quaternion as 7 plain values, or None (see `_floats`)."""
    p, q = _floats(pos3, 3), _floats(quat_xyzw, 4)
    return None if p is None or q is None else (*p, *q)


_MESSAGE_CLASSES = (
    "builtin_interfaces/msg/Time",
    "std_msgs/msg/Header",
    "geometry_msgs/msg/Vector3",
    "geometry_msgs/msg/Wrench",
    "geometry_msgs/msg/WrenchStamped",
    "geometry_msgs/msg/Point",
    "geometry_msgs/msg/Quaternion",
    "geometry_msgs/msg/Pose",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/Transform",
    "geometry_msgs/msg/TransformStamped",
    "tf2_msgs/msg/TFMessage",
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/msg/CameraInfo",
    "sensor_msgs/msg/RegionOfInterest",
)


class RecordingWriter:
    """Context manager that writes one recording.

    Every `write_*` takes the header stamp and the log time, both int64 nanoseconds; they may
    differ (real recorders log later than the sensor stamps). `publisher` names a separate
    connection on the same topic (ROS 1 callerid, an MCAP channel, a ROS 2 QoS profile).
    """

    def __init__(
        self,
        path: str | Path,
        fmt: RecordingFormat = "mcap",
        ros2_storage: Literal["mcap", "sqlite3"] = "mcap",
        *,
        overwrite: bool = False,
        compression: Literal["zstd", "lz4", "none"] = "zstd",  # MCAP chunk compression
    ) -> None:
        if fmt not in ("mcap", "ros2", "ros1"):
            raise ValueError(f"fmt: expected 'mcap', 'ros2' or 'ros1', got {fmt!r}")
        if ros2_storage not in ("mcap", "sqlite3"):
            raise ValueError(f"ros2_storage: expected 'mcap' or 'sqlite3', got {ros2_storage!r}")
        self.path = Path(path)
        self.fmt = fmt
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path}: exists already (pass overwrite=True to replace it)")
        self._overwrite = overwrite
        self._tmp_dir = self.path.parent / f".{self.path.name}.partial-{os.getpid()}"
        if self._tmp_dir.exists():
            shutil.rmtree(self._tmp_dir)
        self._tmp_dir.mkdir(parents=True)
        self._tmp_path = self._tmp_dir / self.path.name
        self._is_ros1 = fmt == "ros1"
        self.typestore: Typestore = get_typestore(Stores.ROS1_NOETIC if self._is_ros1 else Stores.ROS2_HUMBLE)
        if self._is_ros1:
            self.typestore.register(get_types_from_msg(_ROS1_TFMESSAGE[1], _ROS1_TFMESSAGE[0]))
        self._serialize = self.typestore.serialize_ros1 if self._is_ros1 else self.typestore.serialize_cdr
        self._connections: dict[tuple[str, str, str], Any] = {}  # (topic, msgtype, publisher) -> handle
        self._seq: dict[tuple[str, str, str], int] = {}
        self._sidecars: dict[str, dict[str, str]] = {}
        self._closed = False
        self._mcap: McapWriter | None = None
        self._bag: Ros1Writer | Ros2Writer | None = None
        self._mcap_schemas: dict[str, int] = {}
        self._ros2_publishers: dict[tuple[str, str], int] = {}
        self._open(fmt, ros2_storage, compression)
        # Message classes of the writer's typestore, looked up once (hot path).
        self._t = {k: self.typestore.types[k] for k in _MESSAGE_CLASSES}

    def _open(self, fmt: RecordingFormat, ros2_storage: str, compression: str) -> None:
        """The format's writer on the temporary path (renamed into place by close())."""
        if fmt == "mcap":
            self._stream = open(self._tmp_path, "wb")  # noqa: SIM115  (closed in close())
            comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
            self._mcap = McapWriter(self._stream, compression=comp[compression])
            self._mcap.start(profile="ros2", library="irdp")
        elif fmt == "ros2":
            plugin = StoragePlugin.MCAP if ros2_storage == "mcap" else StoragePlugin.SQLITE3
            self._bag = Ros2Writer(self._tmp_path, version=Ros2Writer.VERSION_LATEST, storage_plugin=plugin)
            self._bag.open()
        else:
            self._bag = Ros1Writer(self._tmp_path)
            self._bag.open()

    # ----------------------------------------------------------------- custom types, raw writes
    def register_types(self, msgdef: str, msgtype: str) -> None:
        """Add a message type from its ROS `.msg` text (with `MSG:` sections for nested types).

        The definition is embedded in the recording, so readers decode it without a ROS install.
        """
        self.typestore.register(get_types_from_msg(msgdef, msgtype))

    def msg_class(self, msgtype: str) -> Any:
        """The message class of `msgtype` in this writer's typestore (to build custom messages)."""
        return self.typestore.types[msgtype]

    def header(self, stamp_ns: int, frame_id: str, seq: int = 0) -> Any:
        """A std_msgs/Header for this writer's ROS version (ROS 1 has a sequence number)."""
        t = self._t
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        low, high = _SECONDS_RANGE
        if not low <= sec < high:
            raise ValueError(f"stamp_ns: expected {low} <= seconds < {high} (the message's time field), got {stamp_ns}")
        stamp = t["builtin_interfaces/msg/Time"](sec, nanosec)
        if self._is_ros1:
            return t["std_msgs/msg/Header"](seq, stamp, frame_id)
        return t["std_msgs/msg/Header"](stamp, frame_id)

    def write_raw(self, topic: str, msgtype: str, log_t_ns: int, msg: Any, publisher: str = "") -> None:
        """Serialize and write a message object of any registered type."""
        self.write_serialized(topic, msgtype, log_t_ns, self._serialize(msg, msgtype), publisher)

    def write_serialized(
        self, topic: str, msgtype: str, log_t_ns: int, data: bytes | memoryview, publisher: str = ""
    ) -> None:
        """Write already serialized bytes (CDR for mcap/ros2, ROS 1 for ros1), e.g. a corrupt payload."""
        key = (topic, msgtype, publisher)
        conn = self._connections.get(key)
        if conn is None:
            conn = self._add_connection(key)
        seq = self._seq[key]
        self._seq[key] = seq + 1
        if self._mcap is not None:
            self._mcap.add_message(
                conn, log_time=int(log_t_ns), publish_time=int(log_t_ns), data=bytes(data), sequence=seq
            )
        else:
            assert self._bag is not None
            self._bag.write(conn, int(log_t_ns), data)

    def _add_connection(self, key: tuple[str, str, str]) -> Any:
        topic, msgtype, publisher = key
        if self._mcap is not None:
            schema_id = self._mcap_schemas.get(msgtype)
            if schema_id is None:
                msgdef, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
                schema_id = self._mcap.register_schema(msgtype, SchemaEncoding.ROS2, msgdef.encode())
                self._mcap_schemas[msgtype] = schema_id
            meta = {"callerid": publisher} if publisher else {}
            conn: Any = self._mcap.register_channel(topic, MessageEncoding.CDR, schema_id, meta)
        elif isinstance(self._bag, Ros1Writer):
            conn = self._bag.add_connection(topic, msgtype, typestore=self.typestore, callerid=publisher or None)
        else:
            assert isinstance(self._bag, Ros2Writer)
            # rosbag2 tells connections of one topic and type apart by their QoS profiles.
            n = self._ros2_publishers.setdefault((topic, msgtype), 0)
            self._ros2_publishers[(topic, msgtype)] = n + 1
            qos = _qos(10 + n, latched=topic == "/tf_static")
            conn = self._bag.add_connection(topic, msgtype, typestore=self.typestore, offered_qos_profiles=[qos])
        self._connections[key] = conn
        self._seq[key] = 0
        return conn

    def _hdr(self, topic: str, msgtype: str, stamp_ns: int, frame_id: str) -> Any:
        return self.header(stamp_ns, frame_id, self._seq.get((topic, msgtype, ""), 0))

    def _pack_fixed(
        self,
        topic: str,
        msgtype: str,
        stamp_ns: int,
        strings: tuple[str, ...],
        floats: Sequence[float] | None = None,
        blob: bytes | None = None,
    ) -> bytes | None:
        """A fixed-layout message packed directly: Header + `strings`, then `floats` or the `blob` bytes.

        None when it cannot be packed (non-str ids, no plain floats or bytes, stamps outside int32
        seconds, values struct rejects); the caller then goes the rosbags way, which takes or
        rejects the input exactly as before.
        """
        for text in strings:
            if type(text) is not str:
                return None
        try:
            sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
            low, high = _SECONDS_RANGE
            if not low <= sec < high:
                return None  # header() says why
            head = self._seq.get((topic, msgtype, ""), 0) if self._is_ros1 else _CDR_LE_HEADER
            if blob is not None:
                layout, middle = _fixed_layout(self._is_ros1, strings, "bytes")
                return layout.pack(head, sec, nsec, middle, len(blob)) + blob
            if floats is None:
                return None
            layout, middle = _fixed_layout(self._is_ros1, strings, "d", len(floats))
            return layout.pack(head, sec, nsec, middle, *floats)
        except (struct.error, OverflowError, TypeError, ValueError):  # incl. UnicodeEncodeError
            return None

    # ----------------------------------------------------------------- the stream kinds
    def write_compressed_image(
        self, topic: str, stamp_ns: int, log_t_ns: int, data: bytes, fmt: str = "jpeg", frame_id: str = "camera"
    ) -> None:
        """sensor_msgs/CompressedImage with already encoded bytes (see `images.encode_image`)."""
        mt = "sensor_msgs/msg/CompressedImage"
        payload = self._pack_fixed(topic, mt, stamp_ns, (frame_id, fmt), blob=data if type(data) is bytes else None)
        if payload is not None:
            self.write_serialized(topic, mt, log_t_ns, payload)
            return
        msg = self._t[mt](self._hdr(topic, mt, stamp_ns, frame_id), fmt, np.frombuffer(data, dtype=np.uint8))
        self.write_raw(topic, mt, log_t_ns, msg)

    def write_image(
        self,
        topic: str,
        stamp_ns: int,
        log_t_ns: int,
        rgb_or_mono: np.ndarray,
        encoding: str = "rgb8",
        frame_id: str = "camera",
    ) -> None:
        """sensor_msgs/Image from an RGB (H,W,3) or mono (H,W) uint8 array.

        `encoding` is how it is stored: "bgr8" swaps the channels, so decoding gives back the RGB input.
        """
        if encoding not in _IMAGE_CHANNELS:
            raise ValueError(f"encoding: expected one of {sorted(_IMAGE_CHANNELS)}, got {encoding!r}")
        img = np.asarray(rgb_or_mono)
        channels = _IMAGE_CHANNELS[encoding]
        want_ndim = 2 if channels == 1 else 3
        if img.dtype != np.uint8 or img.ndim != want_ndim or (channels == 3 and img.shape[2] != 3):
            raise ValueError(
                f"{encoding} image: expected uint8 {'(H,W)' if channels == 1 else '(H,W,3)'}, "
                f"got {img.dtype} {img.shape}"
            )
        if encoding == "bgr8":
            img = img[:, :, ::-1]
        h, w = img.shape[:2]
        mt = "sensor_msgs/msg/Image"
        data = np.ascontiguousarray(img).reshape(-1)
        msg = self._t[mt](self._hdr(topic, mt, stamp_ns, frame_id), h, w, encoding, 0, w * channels, data)
        self.write_raw(topic, mt, log_t_ns, msg)

    def write_wrench(
        self, topic: str, stamp_ns: int, log_t_ns: int, wrench6: Sequence[float], frame_id: str = "tcp"
    ) -> None:
        """geometry_msgs/WrenchStamped: Fx,Fy,Fz [N], Tx,Ty,Tz [N m]."""
        mt = "geometry_msgs/msg/WrenchStamped"
        payload = self._pack_fixed(topic, mt, stamp_ns, (frame_id,), _floats(wrench6, 6))
        if payload is not None:
            self.write_serialized(topic, mt, log_t_ns, payload)
            return
        t = self._t
        f = [float(v) for v in wrench6]
        v3 = t["geometry_msgs/msg/Vector3"]
        msg = t[mt](self._hdr(topic, mt, stamp_ns, frame_id), t["geometry_msgs/msg/Wrench"](v3(*f[:3]), v3(*f[3:6])))
        self.write_raw(topic, mt, log_t_ns, msg)

    def write_pose(
        self,
        topic: str,
        stamp_ns: int,
        log_t_ns: int,
        pos3: Sequence[float],
        quat_xyzw: Sequence[float],
        frame_id: str = "base",
    ) -> None:
        """geometry_msgs/PoseStamped; position [m], orientation x,y,z,w."""
        mt = "geometry_msgs/msg/PoseStamped"
        payload = self._pack_fixed(topic, mt, stamp_ns, (frame_id,), _pose7(pos3, quat_xyzw))
        if payload is not None:
            self.write_serialized(topic, mt, log_t_ns, payload)
            return
        t = self._t
        p = [float(v) for v in pos3]
        q = [float(v) for v in quat_xyzw]
        pose = t["geometry_msgs/msg/Pose"](t["geometry_msgs/msg/Point"](*p), t["geometry_msgs/msg/Quaternion"](*q))
        self.write_raw(topic, mt, log_t_ns, t[mt](self._hdr(topic, mt, stamp_ns, frame_id), pose))

    def _transform_stamped(
        self,
        stamp_ns: int,
        pos3: Sequence[float],
        quat_xyzw: Sequence[float],
        frame_id: str,
        child_frame_id: str,
        seq: int,
    ) -> Any:
        t = self._t
        tf = t["geometry_msgs/msg/Transform"](
            t["geometry_msgs/msg/Vector3"](*[float(v) for v in pos3]),
            t["geometry_msgs/msg/Quaternion"](*[float(v) for v in quat_xyzw]),
        )
        return t["geometry_msgs/msg/TransformStamped"](self.header(stamp_ns, frame_id, seq), child_frame_id, tf)

    def write_transform(
        self,
        topic: str,
        stamp_ns: int,
        log_t_ns: int,
        pos3: Sequence[float],
        quat_xyzw: Sequence[float],
        frame_id: str,
        child_frame_id: str,
    ) -> None:
        """geometry_msgs/TransformStamped: pose of `child_frame_id` in `frame_id`."""
        mt = "geometry_msgs/msg/TransformStamped"
        payload = self._pack_fixed(topic, mt, stamp_ns, (frame_id, child_frame_id), _pose7(pos3, quat_xyzw))
        if payload is not None:
            self.write_serialized(topic, mt, log_t_ns, payload)
            return
        seq = self._seq.get((topic, mt, ""), 0)
        self.write_raw(
            topic, mt, log_t_ns, self._transform_stamped(stamp_ns, pos3, quat_xyzw, frame_id, child_frame_id, seq)
        )

    def write_tf(
        self,
        stamp_ns: int,
        log_t_ns: int,
        transforms: Sequence[tuple[Sequence[float], Sequence[float], str, str]],
        topic: str = "/tf",
    ) -> None:
        """tf2_msgs/TFMessage; each transform is (pos3, quat_xyzw, frame_id, child_frame_id), all at `stamp_ns`."""
        mt = "tf2_msgs/msg/TFMessage"
        items = [self._transform_stamped(stamp_ns, p, q, f, c, 0) for p, q, f, c in transforms]
        self.write_raw(topic, mt, log_t_ns, self._t[mt](items))

    def write_camera_info(
        self,
        topic: str,
        stamp_ns: int,
        log_t_ns: int,
        size_wh: tuple[int, int],
        k3x3: Any,
        frame_id: str,
        distortion: Sequence[float] = (0.0, 0.0, 0.0, 0.0, 0.0),
        distortion_model: str = "plumb_bob",
    ) -> None:
        """sensor_msgs/CameraInfo of an unrectified monocular camera: K [px], D, R = I, P = [K | 0].

        ROS 1 names the matrices D, K, R, P; ROS 2 d, k, r, p (same values, row-major).
        """
        mt = "sensor_msgs/msg/CameraInfo"
        k = np.asarray(k3x3, np.float64).reshape(3, 3)
        p = np.hstack([k, np.zeros((3, 1))]).reshape(-1)
        w, h = int(size_wh[0]), int(size_wh[1])
        roi = self._t["sensor_msgs/msg/RegionOfInterest"](0, 0, 0, 0, False)
        d = np.asarray(distortion, np.float64)
        msg = self._t[mt](
            self._hdr(topic, mt, stamp_ns, frame_id),
            h,
            w,
            distortion_model,
            d,
            k.reshape(-1),
            np.eye(3).reshape(-1),
            p,
            0,
            0,
            roi,
        )
        self.write_raw(topic, mt, log_t_ns, msg)

    def write_metadata(self, name: str, values: dict[str, str]) -> None:
        """An MCAP metadata record; for bags a JSON sidecar (`irdp_data.readers.sidecars`)."""
        values = {str(k): str(v) for k, v in values.items()}
        if self._mcap is not None:
            self._mcap.add_metadata(name, values)
        else:
            self._sidecars[name] = values

    # ----------------------------------------------------------------- lifetime
    def close(self) -> None:
        """Finish the file and move it into place."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._mcap is not None:
                self._mcap.finish()
                self._stream.close()
            else:
                assert self._bag is not None
                self._bag.close()
            if self._overwrite:
                self._remove_existing()
            # Sidecars first (inside a bag directory, or beside a .bag): once the recording is
            # visible at `path`, its metadata is too.
            for name, values in self._sidecars.items():
                tmp_side = sidecar_path(self._tmp_path, name)
                tmp_side.write_text(json.dumps(values, indent=1, sort_keys=True))
                if not self._tmp_path.is_dir():
                    os.replace(tmp_side, sidecar_path(self.path, name))
            os.replace(self._tmp_path, self.path)
        finally:
            shutil.rmtree(self._tmp_dir, ignore_errors=True)

    def _remove_existing(self) -> None:
        if self.path.is_dir():
            shutil.rmtree(self.path)
        elif self.path.exists():
            self.path.unlink()
            for name in read_sidecars(self.path):  # its old sidecars
                sidecar_path(self.path, name).unlink()

    def abort(self) -> None:
        """Drop everything written so far; nothing appears at `path`."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._mcap is not None:
                self._stream.close()
            elif self._bag is not None:
                self._bag.abort()
        finally:
            shutil.rmtree(self._tmp_dir, ignore_errors=True)

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
