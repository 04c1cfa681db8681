"""A ROS 1 bag read without its index, record by record in file order, as `rosbag reindex` does.

A recorder that dies leaves its chunks written and no index: the bag header's index position
is 0 or points past the end, and the connection and chunk-info records that close the file
are missing. The chunks still hold everything needed: each one carries the connection record
of every connection it is the first to use, then the message records. This reads them in
order, the last chunk as far as it goes (an uncompressed chunk record by record; bz2 and lz4
chunks as far as their streams decompress), and stops at the first record that is cut or does
not parse. Format: the ROS bag 2.0 specification (records of a length-prefixed header of
`name=value` fields, then length-prefixed data).
"""

from __future__ import annotations

import bz2
import mmap
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any

from rosbags.interfaces import MessageDefinitionFormat

from irdp_data.readers._common import Conn, RecordingBase
from irdp_data.readers._types import TypeRegistry

__all__ = ["Ros1Scan", "Ros1ScanRecording", "scan_ros1"]

_MAGIC_LEN = len(b"#ROSBAG V2.0\n")
_OP_MESSAGE, _OP_CHUNK, _OP_CONNECTION = 0x02, 0x05, 0x07
_U32 = struct.Struct("<I")
_TIME = struct.Struct("<II")
_by_time = itemgetter(1)


def _fields(header: bytes | memoryview) -> dict[str, bytes]:
    """A record header's `name=value` fields (each prefixed by its uint32 length)."""
    out: dict[str, bytes] = {}
    pos = 0
    while pos < len(header):
        (length,) = _U32.unpack_from(header, pos)
        raw = bytes(header[pos + 4 : pos + 4 + length])
        if len(raw) != length or b"=" not in raw:
            raise ValueError(f"a header field cut or without '=' at byte {pos}")
        name, value = raw.split(b"=", 1)
        out[name.decode(errors="replace")] = value
        pos += 4 + length
    return out


def _records(buf: Any, pos: int, end: int) -> Iterator[tuple[int, dict[str, bytes], int, int]]:
    """(record start, header fields, data start, data end) of each whole record in buf[pos:end];
    ends at the first record that is cut. A record whose data is cut is still yielded, with its
    data end past `end`, so a cut chunk can be read as far as it goes."""
    while pos + 4 <= end:
        (head_len,) = _U32.unpack_from(buf, pos)
        if pos + 8 + head_len > end:
            return
        fields = _fields(buf[pos + 4 : pos + 4 + head_len])
        (data_len,) = _U32.unpack_from(buf, pos + 4 + head_len)
        data = pos + 8 + head_len
        yield pos, fields, data, data + data_len
        pos = data + data_len


def _inflate(compression: str, data: Any) -> bytes:
    """A chunk's records, uncompressed as far as its (possibly cut) data goes."""
    if compression == "none":
        return bytes(data)
    if compression == "bz2":
        return bz2.BZ2Decompressor().decompress(bytes(data))
    if compression == "lz4":
        from lz4.frame import LZ4FrameDecompressor  # rosbags' own dependency

        return LZ4FrameDecompressor().decompress(bytes(data))
    raise ValueError(f"unknown chunk compression {compression!r}")


@dataclass
class _Chunk:
    compression: str
    data_start: int
    data_end: int  # may lie past the end of a cut file


@dataclass
class Ros1Scan:
    """What a bag's chunks hold, read without the index."""

    size: int  # bytes in the file
    chunks: list[_Chunk] = field(default_factory=list)
    connections: dict[int, tuple[str, str, str]] = field(default_factory=dict)  # id -> topic, type, definition
    counts: dict[int, int] = field(default_factory=dict)
    first_ns: int | None = None
    last_ns: int | None = None
    readable_bytes: int = 0  # how far the chunks could be read
    stopped: str | None = None  # why the reading stopped before the end of the file

    @property
    def messages(self) -> int:
        return sum(self.counts.values())


def _chunk_messages(buf: Any, chunk: _Chunk, scan: Ros1Scan | None) -> Iterator[tuple[int, int, bytes]]:
    """(connection id, log_t_ns, data) of a chunk's whole message records, in file order; its
    connection records go into `scan` when given."""
    raw = _inflate(chunk.compression, buf[chunk.data_start : min(chunk.data_end, len(buf))])
    for _, fields, start, end in _records(raw, 0, len(raw)):
        if end > len(raw):
            return
        op = fields.get("op", b"\0")[0]
        if op == _OP_CONNECTION and scan is not None:
            conn = _fields(raw[start:end])
            msgtype = conn.get("type", b"").decode(errors="replace")
            pkg, _, name = msgtype.partition("/")
            scan.connections[_U32.unpack(fields["conn"])[0]] = (
                fields["topic"].decode(errors="replace"),
                f"{pkg}/msg/{name}" if name and "/msg/" not in msgtype else msgtype,
                conn.get("message_definition", b"").decode(errors="replace"),
            )
        elif op == _OP_MESSAGE:
            sec, nsec = _TIME.unpack(fields["time"])
            yield _U32.unpack(fields["conn"])[0], sec * 1_000_000_000 + nsec, raw[start:end]


def scan_ros1(path: Path) -> Ros1Scan:
    """Every chunk of the bag in file order, its connections and message counts."""
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        scan = Ros1Scan(size=len(buf))
        try:
            for pos, fields, start, end in _records(buf, _MAGIC_LEN, len(buf)):
                if fields.get("op", b"\0")[0] == _OP_CHUNK:
                    chunk = _Chunk(fields["compression"].decode(errors="replace"), start, end)
                    for conn, t_ns, _ in _chunk_messages(buf, chunk, scan):
                        scan.counts[conn] = scan.counts.get(conn, 0) + 1
                        scan.first_ns = t_ns if scan.first_ns is None else min(scan.first_ns, t_ns)
                        scan.last_ns = t_ns if scan.last_ns is None else max(scan.last_ns, t_ns)
                    scan.chunks.append(chunk)
                scan.readable_bytes = min(end, len(buf))
                if end > len(buf):
                    scan.stopped = f"the record at byte {pos} is cut"
                    break
            else:
                if scan.readable_bytes < len(buf):
                    scan.stopped = f"the record at byte {scan.readable_bytes} is cut"
        except (ValueError, KeyError, struct.error, OSError, EOFError, RuntimeError) as err:
            scan.stopped = f"a record that does not parse near byte {scan.readable_bytes} ({err})"
    return scan


class Ros1ScanRecording(RecordingBase):
    """A ROS 1 bag read from its chunks alone (`scan_ros1`); opened only to salvage one."""

    def __init__(self, path: Path, scan: Ros1Scan, loss: str) -> None:
        super().__init__(path, "ros1", salvage=True)
        self._scan = scan
        types = TypeRegistry(ros1=True)
        for conn_id, (topic, msgtype, definition) in sorted(scan.connections.items()):
            count = scan.counts.get(conn_id, 0)
            self._conns.append(Conn(key=conn_id, topic=topic, msgtype=msgtype, count=count, encoding="ros1"))
            types.add(conn_id, msgtype, MessageDefinitionFormat.MSG, definition)
        self._bind_decoders([types])
        self.note_loss(loss)

    @property
    def start_ns(self) -> int:
        return self._scan.first_ns or 0

    @property
    def end_ns(self) -> int:
        return self._scan.last_ns or 0

    def _raw(self, conns: list[Conn]) -> Iterator[tuple[Any, int, Any]]:
        keys = {c.key for c in conns}
        with open(self.path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            for chunk in self._scan.chunks:
                out = [m for m in _chunk_messages(buf, chunk, None) if m[0] in keys]
                out.sort(key=_by_time)  # a recorder writes a chunk in arrival order; stable within it
                yield from out

    def close(self) -> None:
        pass
