"""What every reader gives: topic listings and decoded messages in log-time order.

The readers (this package) and the writers (`irdp_data.writers`) are the only code that imports
`mcap` or `rosbags`. Decoded messages are plain objects with attribute access
(`msg.header.stamp.sec`), whichever library produced them; turning them into numbers is
`irdp_data.messages`'s job. `Recording` lists everything a reader offers its callers (`inspect`,
the ingest).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, Protocol

__all__ = ["TopicInfo", "RawMessage", "RawRecord", "ConnReader", "Recording", "RecordingWarning"]


class RecordingWarning(UserWarning):
    """A readable recording with a problem worth announcing (e.g. a truncated MCAP salvaged)."""


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str  # ROS 2 spelling, e.g. "geometry_msgs/msg/WrenchStamped" (ROS 1 types normalised)
    count: int
    connections: int  # several connections (publishers / definitions) on one topic happen
    encoding: str  # "cdr", "ros1", or what the file says ("json", ...) for topics we cannot decode
    msgtypes: tuple[str, ...] = ()  # every type seen on the topic (several only in odd files); msgtype is the commonest

    @property
    def decodable(self) -> bool:
        return self.encoding in ("cdr", "ros1")


class RawMessage(NamedTuple):  # a NamedTuple: built once per message, so cheap to make
    topic: str
    msgtype: str
    log_t_ns: int  # when the recorder logged it; sync never uses this, only header stamps
    msg: Any  # decoded message object


class RawRecord(NamedTuple):
    topic: str
    msgtype: str
    log_t_ns: int
    data: Any  # serialized bytes (memoryview / bytes), any encoding
    conn: Any  # the reader's connection key, for Recording.decode


class ConnReader(NamedTuple):
    """How to turn one connection's raw messages into values (see Recording.readers)."""

    key: Any  # the reader's connection key, as raw_by_conn yields it
    topic: str
    msgtype: str
    decode: Callable[[Any, int], Any]  # (bytes, log_t_ns) -> message object; raises DecodeError
    fast: Callable[[Any], Any] | None  # readers._fastcdr parser (tuple or None: use decode), if any


class Recording(Protocol):
    path: Path
    format: str  # "mcap", "ros2-sqlite3", "ros2-mcap", "ros1"
    warnings: list[str]  # one-line announcements (also issued as RecordingWarning)
    metadata: dict[str, dict[str, str]]  # MCAP metadata records, or a bag's JSON sidecars
    losses: list[str]  # with salvage: what was lost, one line each (for the provenance)

    @property
    def topics(self) -> list[TopicInfo]: ...

    @property
    def start_ns(self) -> int: ...  # first log time

    @property
    def end_ns(self) -> int: ...  # last log time

    def messages(self, topics: Iterable[str]) -> Iterator[RawMessage]:
        """Decoded messages of the given topics in log-time order, streamed.

        Raises DecodeError on a message that does not decode, UnsupportedFormatError for a topic
        whose encoding is not ROS (e.g. JSON), MissingStreamError for a topic not in the file.
        """
        ...

    def raw_messages(self, topics: Iterable[str]) -> Iterator[RawRecord]:
        """Undecoded messages of the given topics (any encoding, e.g. JSON), in log-time order."""
        ...

    def decode(self, record: RawRecord) -> RawMessage:
        """Decode one raw record (DecodeError / UnsupportedFormatError when it cannot be)."""
        ...

    def readers(self, topics: Iterable[str]) -> list[ConnReader]:
        """One ConnReader per connection of `topics` (refused like `messages`), for `raw_by_conn`."""
        ...

    def raw_by_conn(self, readers: list[ConnReader]) -> Iterator[tuple[Any, int, Any]]:
        """(connection key, log_t_ns, bytes) of the readers' connections in log-time order, undecoded:
        the fast path of the ingest, which decodes with the matching ConnReader."""
        ...

    def raw_batches_by_conn(self, readers: list[ConnReader]) -> Iterator[list[tuple[Any, int, Any]]]:
        """The records of `raw_by_conn`, in consecutive lists (one per MCAP chunk where there are chunks)."""
        ...

    def note_loss(self, what: str) -> None:
        """With salvage: note one thing lost or kept damaged (listed in `losses`, announced)."""
        ...

    def close(self) -> None: ...

    def __enter__(self) -> Recording: ...

    def __exit__(self, *exc: object) -> None: ...
