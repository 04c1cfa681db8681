"""ROS 1 bags, ROS 2 bag directories (sqlite3 or mcap storage) and intact ROS 2 MCAP files, via rosbags.

rosbags is the fast path: on a 60 s, 176 MB MCAP (30 Hz JPEG, 1 kHz wrench, 500 Hz pose) it read
and deserialized every message at ~9 us a message, against ~21 us with mcap + mcap_ros2's
decoder (`benchmarks/readers.py`). It streams chunk by chunk, so memory stays flat as files grow.
"""

from __future__ import annotations

import contextlib
import operator
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from rosbags.rosbag2 import Reader as Ros2Reader
from rosbags.rosbag2 import ReaderError as Ros2ReaderError
from rosbags.rosbag2.storage_mcap import McapReader as McapStorage
from rosbags.rosbag2.storage_mcap import decompress as mcap_decompress

from irdp_data.errors import UnsupportedFormatError
from irdp_data.readers._common import Conn, RecordingBase
from irdp_data.readers._types import TypeRegistry
from irdp_data.readers.sidecars import read_sidecars

if TYPE_CHECKING:  # ROS 1's reader is imported when a .bag is opened, not for every MCAP
    from rosbags.rosbag1 import Reader as Ros1Reader

__all__ = ["RosbagsRecording"]

_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
# a record's opcode and length, and (read for every record, used for messages) a message's
# channel id, sequence (skipped) and log time
_REC_HEAD = struct.Struct("<BQH4xQ")
_log_time = operator.itemgetter(1)


def _ros2_format(path: Path) -> str:
    if path.is_dir():
        return "ros2-sqlite3" if any(path.glob("*.db3")) else "ros2-mcap"
    return "ros2-sqlite3" if path.suffix == ".db3" else "mcap"


class RosbagsRecording(RecordingBase):
    """A recording rosbags can index: `kind` "ros1" for .bag, "ros2" for bag dirs, .db3 and .mcap files."""

    def __init__(self, path: Path, kind: Literal["ros1", "ros2"], salvage: bool = False) -> None:
        super().__init__(path, "ros1" if kind == "ros1" else _ros2_format(path), salvage)
        ros1 = kind == "ros1"
        refused: tuple[type[Exception], ...] = (Ros2ReaderError, KeyError, ValueError)
        if ros1:
            from rosbags.rosbag1 import Reader as Ros1Reader
            from rosbags.rosbag1 import ReaderError as Ros1ReaderError

            self._reader: Ros1Reader | Ros2Reader = Ros1Reader(path)
            refused += (Ros1ReaderError,)
        else:
            self._reader = Ros2Reader(path)
        try:
            self._reader.open()
        except refused as err:
            what = "ROS 1 bag" if ros1 else "ROS 2 recording"
            raise UnsupportedFormatError(f"unreadable {what}: {err}", file=path) from None
        types = TypeRegistry(ros1=ros1)
        self._rosbags_conn: dict[Any, Any] = {}
        for c in self._reader.connections:
            encoding = "ros1" if ros1 else str(getattr(c.ext, "serialization_format", "cdr"))
            self._conns.append(
                Conn(key=c.id, topic=c.topic, msgtype=c.msgtype, count=int(c.msgcount), encoding=encoding)
            )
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
        # What the library raises on damaged bytes is turned into one line by RecordingBase._checked.
        chunks = self._plain_chunks()
        if chunks is not None:
            for out in self._raw_chunks(chunks, {c.key for c in conns}):
                yield from out
            return
        for connection, log_t_ns, data in self._reader.messages(connections=[self._rosbags_conn[c.key] for c in conns]):
            yield connection.id, log_t_ns, data

    def _raw_batches(self, conns: list[Conn]) -> Iterator[list[tuple[Any, int, Any]]]:
        chunks = self._plain_chunks()
        if chunks is None:
            yield from super()._raw_batches(conns)
            return
        for out in self._raw_chunks(chunks, {c.key for c in conns}):
            if out:
                yield out

    def _plain_chunks(self) -> list[Any] | None:
        """A bare MCAP file's chunks in file order, when reading them one after the other gives
        exactly rosbags' log-time order: chunks whose time ranges do not overlap (what recorders
        write). None otherwise, and for every other kind of file."""
        storage = getattr(self._reader, "storage", None)
        if self.format != "mcap" or not isinstance(storage, McapStorage) or not storage.chunks:
            return None
        if {c.id for c in storage.connections} != set(self._rosbags_conn):
            return None
        chunks = sorted(storage.chunks, key=lambda c: c.chunk_start_offset)
        if any(a.message_end_time > b.message_start_time for a, b in zip(chunks, chunks[1:])):
            return None
        return chunks

    def _raw_chunks(self, chunks: list[Any], keys: set[int]) -> Iterator[list[tuple[int, int, bytes]]]:
        """rosbags' McapReader.messages for plain chunks, without its per-message BytesIO, heap
        merge and generator layers (~2x faster on 1.5 kHz of small messages). The same checks:
        chunk CRC and size (rosbags' decompress), record bounds; stable log-time sort per chunk.
        One list per chunk, in log-time order. The chunks are read and inflated ahead on a
        thread (`_inflated`), the records split here."""
        wanted = [c for c in chunks if any(c.channel_count.get(k, 0) for k in keys)]
        with contextlib.closing(_inflated(self.path, wanted)) as inflated:  # closed: its thread stops
            yield from self._split_chunks(zip(wanted, inflated), keys)

    @staticmethod
    def _split_chunks(inflated: Iterator[tuple[Any, bytes]], keys: set[int]) -> Iterator[list[tuple[int, int, bytes]]]:
        """Each (chunk, its records) -> the chunk's messages of `keys`, in log-time order."""
        for chunk, raw in inflated:
            out: list[tuple[int, int, bytes]] = []
            t_first, t_last = chunk.message_start_time, chunk.message_end_time  # rosbags drops stamps outside
            pos, end = 0, len(raw)
            unpack_len, unpack_rec = _U64.unpack_from, _REC_HEAD.unpack_from
            try:
                while pos < end:
                    try:  # one unpack a record: every record a chunk holds has 23 bytes or more
                        op, length, channel_id, log_t_ns = unpack_rec(raw, pos)
                    except struct.error:  # a short record at the end: too short for a message anyway
                        op, (length,) = raw[pos], unpack_len(raw, pos + 1)
                    body = pos + 9
                    pos = body + length
                    if pos > end:
                        raise Ros2ReaderError(f"record overruns its chunk at offset {chunk.chunk_start_offset}")
                    if op == 0x05:
                        if length < 22:
                            raise Ros2ReaderError(f"message record of {length} bytes")
                        if channel_id in keys and t_first <= log_t_ns <= t_last:
                            out.append((channel_id, log_t_ns, raw[body + 22 : pos]))
            except struct.error as err:
                raise Ros2ReaderError(f"bad record in the chunk at offset {chunk.chunk_start_offset}: {err}") from None
            out.sort(key=_log_time)
            yield out

    def close(self) -> None:
        self._reader.close()


_READ_AHEAD_CHUNKS = 2  # chunks inflated ahead of the caller: bounded memory (an MCAP chunk is ~1-4 MB)


def _inflated(path: Path, chunks: list[Any]) -> Iterator[bytes]:
    """Each chunk's uncompressed records, in order, read and inflated (CRC and size checked) on
    one side thread, `_READ_AHEAD_CHUNKS` ahead of the caller. File reads, zstd/lz4 and crc32
    release the GIL, so this ~60% of reading overlaps the record splitting and everything after
    it on the caller's thread. A chunk's error is raised when the caller reaches that chunk."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    if not chunks:
        return
    with open(path, "rb") as f:  # a handle of its own: the side thread is its only user
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="irdp-read")
        try:
            ahead = deque(pool.submit(_inflate, f, c) for c in chunks[:_READ_AHEAD_CHUNKS])
            for chunk in chunks[_READ_AHEAD_CHUNKS:]:
                raw = ahead.popleft().result()
                ahead.append(pool.submit(_inflate, f, chunk))
                yield raw
            while ahead:
                yield ahead.popleft().result()
        finally:  # also when the caller stops early: nothing more is read
            pool.shutdown(wait=True, cancel_futures=True)


def _inflate(f: Any, chunk: Any) -> bytes:
    """One chunk record's records, uncompressed; rosbags' checks (size, CRC) and errors."""
    f.seek(chunk.chunk_start_offset + 9 + 24)
    (crc,) = _U32.unpack(f.read(4))
    f.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
    compressed = f.read(chunk.compressed_size)
    if len(compressed) != chunk.compressed_size:
        raise Ros2ReaderError("unexpected end of file in a chunk")
    return mcap_decompress(compressed, chunk.compression, chunk.uncompressed_size, crc)
