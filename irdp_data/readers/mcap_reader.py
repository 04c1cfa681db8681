"""Bare MCAP files that rosbags refuses, via the `mcap` library.

Two cases land here: a non-ROS profile or encoding (JSON, protobuf: topics are listed, reading
them raises UnsupportedFormatError), and a truncated file (a recorder that died before writing
the summary). A truncated file is refused (PartialRecordingError, saying where its data ends)
unless opened with salvage=True: then everything up to the last complete record is read, with a
RecordingWarning saying where the file ends; the incomplete chunk is lost. The salvage path reads
in file order (our writers write in log-time order).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from rosbags.interfaces import MessageDefinitionFormat

from irdp_data.errors import PartialRecordingError, UnsupportedFormatError
from irdp_data.readers._common import Conn, RecordingBase
from irdp_data.readers._types import TypeRegistry

__all__ = ["McapRecording", "mcap_metadata", "MCAP_MAGIC"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
_SCHEMA_FORMATS = {
    "ros2msg": MessageDefinitionFormat.MSG,
    "ros1msg": MessageDefinitionFormat.MSG,
    "ros2idl": MessageDefinitionFormat.IDL,
    "omgidl": MessageDefinitionFormat.IDL,
}
_ROS_ENCODINGS = {"cdr": False, "ros1": True}  # message encoding -> is ROS 1


def _normalise_msgtype(name: str) -> str:
    # ROS 1 spells "pkg/Type"; the toolkit uses ROS 2's "pkg/msg/Type" everywhere.
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


def mcap_metadata(path: Path) -> dict[str, dict[str, str]]:
    """Metadata records of an intact MCAP file (empty when it has none or no summary)."""
    with open(path, "rb") as f:
        try:
            return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
        except Exception:  # noqa: BLE001  (a damaged summary must not stop the reading of messages)
            return {}


class McapRecording(RecordingBase):
    def __init__(self, path: Path, salvage: bool = False) -> None:
        super().__init__(path, "mcap", salvage)
        self._file: BinaryIO = open(path, "rb")  # noqa: SIM115  (closed in close())
        self._salvaged = False  # a truncated file: read linearly up to its last complete record
        self._tail_error: str | None = None
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._start_ns = self._end_ns = 0
        try:
            self._open()
        except BaseException:
            self._file.close()
            raise
        registries = {ros1: TypeRegistry(ros1=ros1) for ros1 in (False, True)}
        for ch in self._channels.values():
            ros1 = _ROS_ENCODINGS.get(ch.message_encoding)
            schema = self._schemas.get(ch.schema_id)
            if ros1 is None:
                continue
            if schema is None:
                fmt, text, name = MessageDefinitionFormat.NONE, "", ""
            else:
                fmt = _SCHEMA_FORMATS.get(schema.encoding, MessageDefinitionFormat.NONE)
                text, name = schema.data.decode(errors="replace"), schema.name
            registries[ros1].add(ch.id, _normalise_msgtype(name), fmt, text)
        self._bind_decoders(registries.values())

    def _open(self) -> None:
        reader = make_reader(self._file)
        try:
            reader.get_header()
        except Exception as err:  # noqa: BLE001
            raise UnsupportedFormatError(
                f"not a readable MCAP file ({err or type(err).__name__})", file=self.path
            ) from None
        try:
            summary = reader.get_summary()
            truncated = False
        except Exception:  # noqa: BLE001  (no footer: the recorder did not finish)
            summary, truncated = None, True
        if summary is not None and summary.statistics is not None:
            self._schemas = dict(summary.schemas)
            self._channels = dict(summary.channels)
            counts = dict(summary.statistics.channel_message_counts)
            if summary.statistics.message_count:
                self._start_ns = summary.statistics.message_start_time
                self._end_ns = summary.statistics.message_end_time
            self.metadata = mcap_metadata(self.path)
        else:
            counts = self._scan(truncated)
        for ch in self._channels.values():
            schema = self._schemas.get(ch.schema_id)
            msgtype = _normalise_msgtype(schema.name) if schema is not None and schema.name else "(no schema)"
            self._conns.append(Conn(ch.id, ch.topic, msgtype, int(counts.get(ch.id, 0)), ch.message_encoding or "none"))

    def _records(self) -> Iterator[Any]:
        """Records in file order; stops quietly at a truncated tail, noting why in `_tail_error`."""
        self._file.seek(0)
        it = StreamReader(self._file, skip_magic=False).records
        while True:
            try:
                record = next(it)
            except StopIteration:
                return
            except Exception as err:  # noqa: BLE001  (EndOfFile, bad lengths, a cut compressed chunk)
                self._tail_error = str(err) or type(err).__name__
                return
            yield record

    def _scan(self, truncated: bool) -> dict[int, int]:
        counts: dict[int, int] = {}
        first = last = None
        good_offset = 0
        for record in self._records():
            good_offset = self._file.tell()
            if isinstance(record, Message):
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                first = record.log_time if first is None else min(first, record.log_time)
                last = record.log_time if last is None else max(last, record.log_time)
            elif isinstance(record, Schema):
                self._schemas[record.id] = record
            elif isinstance(record, Channel):
                self._channels[record.id] = record
            elif isinstance(record, Metadata):
                self.metadata[record.name] = dict(record.metadata)
        self._start_ns, self._end_ns = first or 0, last or 0
        if truncated or self._tail_error is not None:
            self._salvaged = True
            end = "no message" if last is None else f"the last at log time {last / 1e9:.6f}s"
            what = (
                f"truncated MCAP ({self._tail_error or 'no footer'}): {sum(counts.values())} messages readable "
                f"in the first {good_offset} of {self.path.stat().st_size} bytes, {end}"
            )
            if not self.salvage:
                raise PartialRecordingError(
                    f"{what}; the rest is lost (--salvage keeps what can be read)", file=self.path
                )
            self.losses.append(f"{what}; the rest is lost")
            self._warn(f"{what}: salvaged, the rest is lost")
        return counts

    @property
    def start_ns(self) -> int:
        return int(self._start_ns)

    @property
    def end_ns(self) -> int:
        return int(self._end_ns)

    def _raw(self, conns: list[Conn]) -> Iterator[tuple[Any, int, Any]]:
        keys = {c.key for c in conns}
        if not self._salvaged:
            reader = make_reader(self._file)
            for _, ch, m in reader.iter_messages(topics=sorted({c.topic for c in conns}), log_time_order=True):
                if ch.id in keys:
                    yield ch.id, m.log_time, m.data
            return
        for r in self._records():
            if isinstance(r, Message) and r.channel_id in keys:
                yield r.channel_id, r.log_time, r.data

    def close(self) -> None:
        self._file.close()
