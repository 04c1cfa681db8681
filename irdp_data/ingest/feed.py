"""A recording's raw messages -> checked samples -> StampCleaner per stream -> GridSync."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from irdp_data.errors import BadValueError
from irdp_data.ingest.decode import Compressed
from irdp_data.ingest.streams import KINDS, StreamChoice
from irdp_data.ingest.tf_chain import TfChain
from irdp_data.ingest_config import IngestConfig
from irdp_data.readers._fastcdr import BULK_WIDTH, bulk_floats
from irdp_data.readers.base import ConnReader
from irdp_data.sync import GridSync, StampCleaner, StampRefusal

__all__ = ["Feeder", "Handler", "MAX_FORCE_N", "MAX_TORQUE_NM", "MAX_POSITION_M"]

Handler = Callable[[Any, int], None]  # (serialized message, log_t_ns) -> None
Record = tuple[Any, int, Any]  # (connection key, log_t_ns, serialized message), as the readers give them

# The bulk fast path (take_batch) is on unless IRDP_BULK_PARSE=0: a switch for the tests that
# compare it with the message-by-message path, not a user option (both give the same dataset).
BULK_ENV = "IRDP_BULK_PARSE"

# Bounds past which a value is refused as physically absurd (a corrupt or mis-scaled message):
# 100 kN and 10 kN m are above the range of industrial 6-axis sensors; 1 km from the robot's base.
# Each is far inside float32 (3.4e38), so a stored value can never overflow to inf.
MAX_FORCE_N = 1e5
MAX_TORQUE_NM = 1e4
MAX_POSITION_M = 1e3


class Feeder:
    """Chosen connections' raw messages -> checked samples -> StampCleaner per stream -> GridSync.

    One bound handler per connection, no per-message generators or numpy calls: this loop runs
    once per message (1.5 kHz of wrench and pose in a typical recording) on the thread that
    reads. Standard WrenchStamped / PoseStamped / CompressedImage connections are parsed with
    the readers' struct-based parsers; anything else (and any message those decline) goes
    through the generic deserializer and `irdp_data.messages`, with the same checks after.

    `take_batch` is the bulk path for a reader's batch (one MCAP chunk): the wrench and pose
    messages of a standard connection that alone feeds its stream are parsed with numpy at once,
    checked at once and pushed at once, when that is provably what one by one would do (same
    layout, values in bounds, stamps in order: `StampCleaner.push_many`); anything else in the
    batch, or a connection whose batch is irregular, goes message by message in log order.
    """

    _FAST_KIND = {"wrench": "wrench", "pose": "pose", "camera": "image"}  # stream -> fast parser kind

    def __init__(
        self, choice: StreamChoice, cfg: IngestConfig, file: str, sync: GridSync, tf_chain: TfChain | None
    ) -> None:
        from irdp_data import messages

        self._m = messages
        self.file = file
        self.choice = choice
        self.sync = sync
        self.tf = tf_chain
        self.cleaners = {
            k: StampCleaner(round(cfg.reorder_window_s * 1e9), round(cfg.max_gap_s * 1e9)) for k in choice.topics
        }
        self._offset = {k: round(getattr(cfg, f"{k}_offset_s") * 1e9) for k in KINDS}
        self.kinds: dict[str, list[str]] = {}  # topic -> streams (or "tf_static") it feeds
        for kind, topic in choice.topics.items():
            self.kinds.setdefault(topic, []).append(kind)
        if self.tf is not None and self.tf.static_topic:
            self.kinds.setdefault(self.tf.static_topic, []).append("tf_static")
        self._bulk: dict[Any, tuple[str, str]] = {}  # connection key -> (stream, topic), filled by bind
        self._bulk_on = os.environ.get(BULK_ENV, "1") != "0"
        self.failed_key: Any = None  # the connection whose message raised in take_batch

    def bind(self, readers: list[ConnReader]) -> dict[Any, Handler]:
        """Connection key -> handler(bytes, log_t_ns), for the readers of `self.kinds`' topics."""
        from irdp_data.readers import STANDARD_KIND

        handlers = {}
        n_conns = {t: sum(r.topic == t for r in readers) for t in self.kinds}
        for r in readers:
            kinds = self.kinds[r.topic]
            fast_kind = STANDARD_KIND.get(r.msgtype) if r.fast is not None else None
            if (
                len(kinds) == 1
                and fast_kind is not None
                and fast_kind == self._FAST_KIND.get(kinds[0])
                and not (kinds[0] == "pose" and self.tf)
            ):
                handlers[r.key] = getattr(self, f"_fast_{kinds[0]}")(r)
                # one connection per stream: its cleaner sees its messages alone, in their order
                if self._bulk_on and kinds[0] in BULK_WIDTH and n_conns[r.topic] == 1:
                    self._bulk[r.key] = (kinds[0], r.topic)
            else:
                handlers[r.key] = self._generic(r, kinds)
        return handlers

    # -- the bulk path ----------------------------------------------------------------------
    def take_batch(self, batch: list[Record], handlers: dict[Any, Handler]) -> None:
        """A reader's batch of records (log-time order), as handling each in turn would.

        A bulk stream's part is taken at once only when it is known to raise nothing (in bounds,
        stamps in order); the other streams are independent of it (a cleaner per stream, the grid
        is order-free across streams), so the first error of the rest, taken in log order, is the
        first error of the batch. On an error, `failed_key` names the connection it came from."""
        done: set[Any] = set()
        for key, (kind, _) in self._bulk.items():
            datas = [d for k, _, d in batch if k == key]
            if datas and self._take_many(kind, datas):
                done.add(key)
        rest = [r for r in batch if r[0] not in done] if done else batch
        key = None
        try:
            for key, log_t_ns, data in rest:
                handlers[key](data, log_t_ns)
        except BaseException:
            self.failed_key = key
            raise

    def _take_many(self, kind: str, datas: list[Any]) -> bool:
        """One connection's messages of a batch parsed, checked and pushed at once; False (and
        nothing changed) when any of them needs the message-by-message path."""
        parsed = bulk_floats(datas, BULK_WIDTH[kind])
        if parsed is None:
            return False
        stamps, v = parsed
        t_ns = (stamps + self._offset[kind]).tolist()
        if kind == "wrench":
            if not (np.all(np.abs(v[:, :3]) <= MAX_FORCE_N) and np.all(np.abs(v[:, 3:]) <= MAX_TORQUE_NM)):
                return False
            released = self.cleaners["wrench"].push_many(t_ns, v.tolist())
            if released is None:
                return False
            self.sync.add_wrenches(*released)
            return True
        pos, quat = v[:, :3], v[:, 3:]
        norm = np.array(list(map(math.hypot, *quat.T.tolist())))  # math.hypot: the bits `pose` gets
        if not (np.all(np.abs(pos) <= MAX_POSITION_M) and np.all(np.isfinite(norm)) and np.all(norm > 1e-6)):
            return False
        items = list(zip(pos.tolist(), (quat / norm[:, None]).tolist()))
        released = self.cleaners["pose"].push_many(t_ns, items)
        if released is None:
            return False
        self.sync.add_poses(released[0], [(*p, *q) for p, q in released[1]])
        return True

    # -- per connection handlers -----------------------------------------------------------
    # A message the struct parser does not take (it returns None) goes the generic way.
    def _fast_wrench(self, r: ConnReader) -> Handler:
        parse, slow, topic, add = r.fast, self._generic(r, ["wrench"]), r.topic, self.wrench

        def handle(data: Any, log_t_ns: int) -> None:
            v = parse(data)
            if v is None:
                slow(data, log_t_ns)
            else:
                add(v[0], v[1], topic)

        return handle

    def _fast_pose(self, r: ConnReader) -> Handler:
        parse, slow, topic, add = r.fast, self._generic(r, ["pose"]), r.topic, self.pose

        def handle(data: Any, log_t_ns: int) -> None:
            v = parse(data)
            if v is None:
                slow(data, log_t_ns)
            else:
                add(v[0], v[1], v[2], topic)

        return handle

    def _fast_camera(self, r: ConnReader) -> Handler:
        parse, slow, add = r.fast, self._generic(r, ["camera"]), self.frame

        def handle(data: Any, log_t_ns: int) -> None:
            v = parse(data)
            if v is None:
                slow(data, log_t_ns)
            else:
                add(v[0], Compressed(v[1], v[2], v[0]))

        return handle

    def _generic(self, r: ConnReader, kinds: list[str]) -> Handler:
        decode, topic, take = r.decode, r.topic, self.take_message

        def handle(data: Any, log_t_ns: int) -> None:
            take(decode(data, log_t_ns), kinds, topic)

        return handle

    def take_message(self, msg: Any, kinds: list[str], topic: str) -> None:
        """One decoded message object (any ROS 1 / ROS 2 type `irdp_data.messages` reads) into the
        streams `kinds` it feeds; what the ingest's generic path and `irdp_data.live` both call."""
        m = self._m
        for kind in kinds:
            if kind == "camera":
                self.frame(m.stamp_ns(msg), msg)
            elif kind == "wrench":
                t = m.stamp_ns(msg)
                self.wrench(t, m.wrench6(msg).tolist(), topic)  # plain floats: numpy per sample costs more
            elif kind == "pose":
                self.pose_msg(msg, topic)
            else:
                assert self.tf is not None
                self.tf.update(msg, m, static=True)

    # -- checks, then the cleaners and the grid ---------------------------------------------
    # Public: `irdp_data.live` feeds samples through these same checks, offsets and cleaners.
    def frame(self, stamp_ns: int, handle: Any) -> None:
        for t_ns, h in self.cleaners["camera"].push(stamp_ns + self._offset["camera"], handle):
            self.sync.add_frame(t_ns, h)

    def wrench(self, stamp_ns: int, w: Sequence[float], topic: str) -> None:
        t = stamp_ns + self._offset["wrench"]
        # NaN fails every comparison, so one test refuses NaN, inf and absurd values alike
        if not (
            abs(w[0]) <= MAX_FORCE_N
            and abs(w[1]) <= MAX_FORCE_N
            and abs(w[2]) <= MAX_FORCE_N
            and abs(w[3]) <= MAX_TORQUE_NM
            and abs(w[4]) <= MAX_TORQUE_NM
            and abs(w[5]) <= MAX_TORQUE_NM
        ):
            what = (
                "non-finite"
                if not math.isfinite(sum(w))
                else f"absurd (beyond {MAX_FORCE_N:g} N / {MAX_TORQUE_NM:g} N m)"
            )
            raise BadValueError(f"{what} wrench {list(w)}", file=self.file, topic=topic, t_ns=t)
        for t_ns, value in self.cleaners["wrench"].push(t, w):
            self.sync.add_wrench(t_ns, value)

    def pose_msg(self, msg: Any, topic: str) -> None:
        if self.tf is not None:
            found = self.tf.update(msg, self._m)
            if found is None:
                return
            self.pose(*found, topic)
        else:
            pos_a, quat_a = self._m.pose7(msg)
            self.pose(self._m.stamp_ns(msg), pos_a.tolist(), quat_a.tolist(), topic)

    def pose(self, stamp_ns: int, pos: Sequence[float], quat: Sequence[float], topic: str) -> None:
        t = stamp_ns + self._offset["pose"]
        qx, qy, qz, qw = quat
        norm = math.hypot(qx, qy, qz, qw)
        if not (
            abs(pos[0]) <= MAX_POSITION_M
            and abs(pos[1]) <= MAX_POSITION_M
            and abs(pos[2]) <= MAX_POSITION_M
            and math.isfinite(norm)
            and norm > 1e-6
        ):
            why = "" if math.isfinite(sum(pos)) else " (non-finite)"
            if math.isfinite(sum(pos)) and max(map(abs, pos)) > MAX_POSITION_M:
                why = f" (position beyond {MAX_POSITION_M:g} m)"
            raise BadValueError(f"invalid pose{why} {list(pos)} {list(quat)}", file=self.file, topic=topic, t_ns=t)
        for t_ns, (p, q) in self.cleaners["pose"].push(t, (pos, (qx / norm, qy / norm, qz / norm, qw / norm))):
            self.sync.add_pose(t_ns, p, q)

    def finish(self) -> None:
        """Release what the cleaners still hold and close the grid (end of the recording)."""
        add = {"camera": self.sync.add_frame, "wrench": self.sync.add_wrench}
        for kind, cleaner in self.cleaners.items():
            try:
                released = cleaner.finish()
            except StampRefusal as err:
                err.kind = kind
                raise
            for t_ns, value in released:
                if kind == "pose":
                    self.sync.add_pose(t_ns, value[0], value[1])
                else:
                    add[kind](t_ns, value)
        self.sync.finish()
