"""ROS 1 bags, ROS 2 bag directories (sqlite3 or mcap storage) and intact ROS 2 MCAP files, via rosbags.

rosbags is the fast path: on a 60 s, 176 MB MCAP (30 Hz JPEG, 1 kHz wrench, 500 Hz pose) it read
and deserialized every message at ~9 us a message, against ~21 us with mcap + mcap_ros2's
decoder (`benchmarks/readers.py`). It streams chunk by chunk, so memory stays flat as files grow.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from rosbags.rosbag1 import Reader as Ros1Reader
from rosbags.rosbag1 import ReaderError as Ros1ReaderError
from rosbags.rosbag2 import Reader as Ros2Reader
from rosbags.rosbag2 import ReaderError as Ros2ReaderError

from irdp_data.errors import UnsupportedFormatError
from irdp_data.readers._common import Conn, RecordingBase
from irdp_data.readers._types import TypeRegistry
from irdp_data.readers.sidecars import read_sidecars

__all__ = ["RosbagsRecording"]


def _ros2_format(path: Path) -> str:
    if path.is_dir():
        return "ros2-sqlite3" if any(path.glob("*.db3")) else "ros2-mcap"
    return "ros2-sqlite3" if path.suffix == ".db3" else "mcap"


class RosbagsRecording(RecordingBase):
    """A recording rosbags can index: `kind` "ros1" for .bag, "ros2" for bag dirs, .db3 and .mcap files."""

    def __init__(self, path: Path, kind: Literal["ros1", "ros2"]) -> None:
        super().__init__(path, "ros1" if kind == "ros1" else _ros2_format(path))
        ros1 = kind == "ros1"
        self._reader: Ros1Reader | Ros2Reader = Ros1Reader(path) if ros1 else Ros2Reader(path)
        try:
            self._reader.open()
        except (Ros1ReaderError, Ros2ReaderError, KeyError, ValueError) as err:
            what = "ROS 1 bag" if ros1 else "ROS 2 recording"
            raise UnsupportedFormatError(f"unreadable {what}: {err}", file=path) from None
        types = TypeRegistry(ros1=ros1)
        self._rosbags_conn: dict[Any, Any] = {}
        for c in self._reader.connections:
            encoding = "ros1" if ros1 else str(getattr(c.ext, "serialization_format", "cdr"))
            self._conns.append(Conn(key=c.id, topic=c.topic, msgtype=c.msgtype, count=int(c.msgcount), encoding=encoding))
            self._rosbags_conn[c.id] = c
            if encoding in ("cdr", "ros1"):
                types.add(c.id, c.msgtype, c.msgdef.format, c.msgdef.data)
        self._bind_decoders([types])
        self.metadata = read_sidecars(path) if self.format != "mcap" else {}

    @property
    def start_ns(self) -> int:
        return int(self._reader.start_time) if self._reader.message_count else 0

    @property
    def end_ns(self) -> int:
        # rosbags' end_time is one past the last message
        return int(self._reader.end_time) - 1 if self._reader.message_count else 0

    def _raw(self, conns: list[Conn]) -> Iterator[tuple[Any, int, Any]]:
        try:
            for connection, log_t_ns, data in self._reader.messages(connections=[self._rosbags_conn[c.key] for c in conns]):
                yield connection.id, log_t_ns, data
        except (Ros1ReaderError, Ros2ReaderError) as err:
            raise UnsupportedFormatError(f"cannot read on: {err}", file=self.path) from None

    def close(self) -> None:
        self._reader.close()
