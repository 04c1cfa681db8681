"""What every reader gives: topic listings and decoded messages in log-time order.

A reader is the only code that imports `mcap` or `rosbags`. Decoded messages are plain objects
with attribute access (`msg.header.stamp.sec`), whichever library produced them; turning them
into numbers is `irdp_data.messages`'s job.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

__all__ = ["TopicInfo", "RawMessage", "Recording"]


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str  # ROS 2 spelling, e.g. "geometry_msgs/msg/WrenchStamped" (ROS 1 types normalised)
    count: int
    connections: int  # several connections (publishers / definitions) on one topic happen
    encoding: str  # "cdr", "ros1", or what the file says ("json", ...) for topics we cannot decode


@dataclass(frozen=True)
class RawMessage:
    topic: str
    msgtype: str
    log_t_ns: int  # when the recorder logged it; sync never uses this, only header stamps
    msg: Any  # decoded message object


class Recording(Protocol):
    path: Path
    format: str  # "mcap", "ros2-sqlite3", "ros2-mcap", "ros1"

    @property
    def topics(self) -> list[TopicInfo]: ...

    @property
    def start_ns(self) -> int: ...  # first log time

    @property
    def end_ns(self) -> int: ...  # last log time

    def messages(self, topics: Iterable[str]) -> Iterator[RawMessage]:
        """Decoded messages of the given topics in log-time order; raises DecodeError on a bad one."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> "Recording": ...

    def __exit__(self, *exc: object) -> None: ...
