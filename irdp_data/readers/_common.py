"""What the two reader back ends share: topic bookkeeping, topic checks, warnings, context manager."""

from __future__ import annotations

import warnings
from collections import Counter
from collections.abc import Collection, Iterable, Iterator
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from typing import Any

from irdp_data.errors import (
    CorruptRecordingError,
    DecodeError,
    IrdpError,
    MissingStreamError,
    PartialRecordingError,
    UnsupportedFormatError,
)
from irdp_data.readers._types import TypeRegistry
from irdp_data.readers.base import ConnReader, RawMessage, RawRecord, RecordingWarning, TopicInfo

__all__ = ["Conn", "ConnReader", "RecordingBase", "topic_infos"]

_BATCH = 2048  # records per batch where the back end does not read in chunks
_key_of = itemgetter(0)


@dataclass(frozen=True)
class Conn:
    """One connection (publisher / channel) as both back ends see it."""

    key: Any  # back end's id for it
    topic: str
    msgtype: str
    count: int
    encoding: str


def topic_infos(conns: Iterable[Conn]) -> list[TopicInfo]:
    by_topic: dict[str, list[Conn]] = {}
    for c in conns:
        by_topic.setdefault(c.topic, []).append(c)
    infos = []
    for name in sorted(by_topic):
        group = by_topic[name]
        types: Counter[str] = Counter()
        for c in group:
            types[c.msgtype] += c.count
        encodings = sorted({c.encoding for c in group})
        infos.append(
            TopicInfo(
                name=name,
                msgtype=types.most_common(1)[0][0],
                count=sum(c.count for c in group),
                connections=len(group),
                encoding=encodings[0] if len(encodings) == 1 else "+".join(encodings),
                msgtypes=tuple(sorted(types)),
            )
        )
    return infos


class RecordingBase:
    """Shared state, checks and decoding; subclasses fill `_conns`, call `_bind_decoders`, and
    implement `_raw(conns)` (yielding (conn key, log_t_ns, bytes) in log-time order) and `close`."""

    path: Path
    format: str

    def __init__(self, path: Path, fmt: str, salvage: bool = False) -> None:
        self.path = path
        self.format = fmt
        self.salvage = salvage  # read what can be read of a damaged file (losses noted) instead of refusing it
        self.losses: list[str] = []  # with salvage: what was lost, one line each (for the provenance)
        self.warnings: list[str] = []
        self.metadata: dict[str, dict[str, str]] = {}
        self._conns: list[Conn] = []
        self._topics: list[TopicInfo] | None = None
        self._decoders: dict[Any, Any] = {}  # conn key -> deserializer
        self._why_not: dict[Any, str] = {}  # conn key -> why it cannot be decoded
        self._fast: dict[Any, Any] = {}  # conn key -> struct-based parser (standard high-rate types)

    def _bind_decoders(self, registries: Collection[TypeRegistry]) -> None:
        for reg in registries:
            reg.build()
        for c in self._conns:
            for reg in registries:
                if (des := reg.deserializer(c.key)) is not None:
                    self._decoders[c.key] = des
                    if (fast := reg.fast(c.key)) is not None:
                        self._fast[c.key] = fast
                    break
                if (why := reg.error(c.key)) is not None:
                    self._why_not[c.key] = why

    @property
    def topics(self) -> list[TopicInfo]:
        if self._topics is None:
            self._topics = topic_infos(self._conns)
        return self._topics

    def _warn(self, message: str) -> None:
        line = " ".join(f"{self.path}: {message}".split())
        self.warnings.append(line)
        warnings.warn(line, RecordingWarning, stacklevel=3)

    def _select(self, topics: Iterable[str], ros_only: bool = True) -> list[Conn]:
        """Connections of `topics`; refuses unknown topics and (with ros_only) non-ROS encodings."""
        wanted = list(dict.fromkeys(topics))
        have = {t.name for t in self.topics}
        for topic in wanted:
            if topic not in have:
                known = ", ".join(sorted(have)) or "none"
                raise MissingStreamError(
                    f"no such topic in the recording (topics: {known})", file=self.path, topic=topic
                )
        chosen = [c for c in self._conns if c.topic in set(wanted)]
        for c in chosen:
            if ros_only and c.encoding not in ("cdr", "ros1"):
                self._refuse(c)
        return chosen

    def _raw(self, conns: list[Conn]) -> Iterator[tuple[Any, int, Any]]:
        raise NotImplementedError

    def _raw_batches(self, conns: list[Conn]) -> Iterator[list[tuple[Any, int, Any]]]:
        """`_raw` in consecutive lists (a back end that reads in chunks yields one per chunk).
        What was read before a failure is yielded before the failure is raised."""
        batch: list[tuple[Any, int, Any]] = []
        try:
            for rec in self._raw(conns):
                batch.append(rec)
                if len(batch) >= _BATCH:
                    yield batch
                    batch = []
        except Exception:
            if batch:
                yield batch
            raise
        if batch:
            yield batch

    def _checked(self, conns: list[Conn]) -> Iterator[tuple[Any, int, Any]]:
        """`_raw`, with two guarantees: whatever the reader library raises on damaged bytes
        becomes one CorruptRecordingError naming the file, topic and time where reading stopped;
        and a stream that ends with fewer (or more) messages than the file's own index lists is
        a PartialRecordingError. With `salvage` both end the stream instead, noted in `losses`."""
        counts = dict.fromkeys((c.key for c in conns), 0)
        last: tuple[Any, int, Any] | None = None
        try:
            for last in self._raw(conns):
                counts[last[0]] += 1
                yield last
        except IrdpError:
            raise
        except Exception as err:  # noqa: BLE001  (zstd, struct, OverflowError, MemoryError, apsw, asserts ...)
            self._reader_failed(conns, err, last)
        self._check_counts(conns, counts, None if last is None else last[1])

    def _checked_batches(self, conns: list[Conn]) -> Iterator[list[tuple[Any, int, Any]]]:
        """`_checked` in consecutive lists of the same records, with the same guarantees."""
        counts: Counter[Any] = Counter(dict.fromkeys((c.key for c in conns), 0))
        last: tuple[Any, int, Any] | None = None
        try:
            for batch in self._raw_batches(conns):
                counts.update(map(_key_of, batch))
                last = batch[-1]
                yield batch
        except IrdpError:
            raise
        except Exception as err:  # noqa: BLE001  (as in _checked)
            self._reader_failed(conns, err, last)
        self._check_counts(conns, counts, None if last is None else last[1])

    def _reader_failed(self, conns: list[Conn], err: Exception, last: tuple[Any, int, Any] | None) -> None:
        topic = next((c.topic for c in conns if last is not None and c.key == last[0]), None)
        reason = f"damaged recording: the reader failed ({type(err).__name__}: {err})"
        if last is not None:
            reason += f" after the message at log time {last[1] / 1e9:.6f}s (t)"
        if not self.salvage:
            raise CorruptRecordingError(
                f"{reason}; --salvage keeps what can be read",
                file=self.path,
                topic=topic,
                t_ns=None if last is None else last[1],
            ) from None
        self.note_loss(reason)

    def _check_counts(self, conns: list[Conn], counts: dict[Any, int], end_ns: int | None) -> None:
        by_topic: dict[str, list[int]] = {}
        for c in conns:
            got_promised = by_topic.setdefault(c.topic, [0, 0])
            got_promised[0] += counts[c.key]
            got_promised[1] += c.count
        short = {t: gp for t, gp in by_topic.items() if gp[0] != gp[1]}
        if not short:
            return
        what = "; ".join(
            f"topic {t}: the index lists {p} messages, {g} could be read" for t, (g, p) in sorted(short.items())
        )
        end = "no message" if end_ns is None else f"the data read ends at log time {end_ns / 1e9:.6f}s"
        if not self.salvage:
            raise PartialRecordingError(
                f"partial recording: {what}, {end}; --salvage keeps what can be read", file=self.path
            )
        self.note_loss(f"{what}, {end}")

    def note_loss(self, what: str) -> None:
        """Record (and announce) something salvage dropped or kept damaged, for the provenance."""
        self.losses.append(" ".join(what.split()))
        self._warn(f"salvaged: {what}")

    def raw_messages(self, topics: Iterable[str]) -> Iterator[RawRecord]:
        """Undecoded messages of any encoding, in log-time order (for counting and stamps)."""
        conns = self._select(topics, ros_only=False)
        by_key = {c.key: c for c in conns}
        for key, log_t_ns, data in self._checked(conns):
            c = by_key[key]
            yield RawRecord(c.topic, c.msgtype, log_t_ns, data, key)

    def decode(self, record: RawRecord) -> RawMessage:
        """Decode one raw record; DecodeError / UnsupportedFormatError say why it cannot be."""
        des = self._decoders.get(record.conn)
        if des is None:
            self._refuse(next(c for c in self._conns if c.key == record.conn))
        try:
            msg = des(record.data)
        except Exception as err:  # noqa: BLE001  (deserializers raise several kinds on bad bytes)
            raise self._decode_error(record.topic, record.msgtype, record.log_t_ns, err) from None
        return RawMessage(record.topic, record.msgtype, record.log_t_ns, msg)

    def _decode_error(self, topic: str, msgtype: str, log_t_ns: int, err: BaseException) -> DecodeError:
        reason = str(err) or type(err).__name__
        return DecodeError(
            f"cannot decode {msgtype} (t is the log time): {reason}", file=self.path, topic=topic, t_ns=log_t_ns
        )

    def messages(self, topics: Iterable[str]) -> Iterator[RawMessage]:
        conns = self._select(topics)
        for c in conns:
            if c.key not in self._decoders:
                self._refuse(c)
        table = {c.key: (self._decoders[c.key], c.topic, c.msgtype) for c in conns}
        for key, log_t_ns, data in self._checked(conns):
            des, topic, msgtype = table[key]
            try:
                msg = des(data)
            except Exception as err:  # noqa: BLE001
                raise self._decode_error(topic, msgtype, log_t_ns, err) from None
            yield RawMessage(topic, msgtype, log_t_ns, msg)

    def readers(self, topics: Iterable[str]) -> list[ConnReader]:
        """One ConnReader per connection of `topics` (refused like `messages`), for `raw_by_conn`."""
        conns = self._select(topics)
        for c in conns:
            if c.key not in self._decoders:
                self._refuse(c)
        return [ConnReader(c.key, c.topic, c.msgtype, self._decode_fn(c), self._fast.get(c.key)) for c in conns]

    def _decode_fn(self, c: Conn) -> Any:
        des, topic, msgtype = self._decoders[c.key], c.topic, c.msgtype

        def decode(data: Any, log_t_ns: int) -> Any:
            try:
                return des(data)
            except Exception as err:  # noqa: BLE001
                raise self._decode_error(topic, msgtype, log_t_ns, err) from None

        return decode

    def raw_by_conn(self, readers: list[ConnReader]) -> Iterator[tuple[Any, int, Any]]:
        """(connection key, log_t_ns, bytes) of the readers' connections in log-time order, undecoded:
        the caller decodes with the matching ConnReader (its fast parser first, if any)."""
        by_key = {c.key: c for c in self._conns}
        return self._checked([by_key[r.key] for r in readers])

    def raw_batches_by_conn(self, readers: list[ConnReader]) -> Iterator[list[tuple[Any, int, Any]]]:
        """`raw_by_conn` in consecutive lists (one per MCAP chunk where the file has chunks), so
        the caller can parse a batch of one connection's messages at once."""
        by_key = {c.key: c for c in self._conns}
        return self._checked_batches([by_key[r.key] for r in readers])

    def _refuse(self, c: Conn) -> None:
        if c.encoding not in ("cdr", "ros1"):
            raise UnsupportedFormatError(
                f"unsupported message encoding {c.encoding} on topic {c.topic}", file=self.path, topic=c.topic
            )
        why = self._why_not.get(c.key, "no decoder")
        raise DecodeError(f"cannot decode {c.msgtype}: {why}", file=self.path, topic=c.topic)

    def __enter__(self) -> RecordingBase:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()  # type: ignore[attr-defined]

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.format} {self.path}>"
