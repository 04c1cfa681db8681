"""Recordings to a synchronized Zarr dataset, one episode per input.

  irdp-data ingest demos/*.mcap bags/run3/ old/run1.bag --out flip.zarr
  irdp-data ingest forces.bag --no-camera --wrench-topic /netft_data --out push.zarr
  irdp-data ingest run.mcap --config ingest.yaml --rate 20 --out run.zarr

Inputs are bare .mcap files, ROS 2 bag directories (sqlite3 or mcap storage) and ROS 1 .bag
files. With one topic of each kind (camera, wrench, pose) the topics are found by message type;
among several pose topics, names that say "cmd", "command", "desired", "target" or "goal" are
commands, not measurements, and are passed over. Otherwise choose with the topic flags.

Synchronization uses header stamps only: a grid at --rate from the first instant all streams
have data to the last; pose linear + slerp, wrench linear (or a causal mean, --wrench-mean),
camera the newest frame at or before the grid time. The wrench is rotated into the world frame
with the TCP orientation at the same instant, then the adaptive stiffness and virtual target are
computed (paper Sec. III-C). Each episode is committed whole or not at all; a source already in
the dataset (same sha256) is skipped. Every option can live in a YAML/TOML --config file; flags
override it; the resolved configuration is stored in the dataset.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import math
import os
import shutil
import sys
import time
import uuid
import warnings as warnings_module
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from irdp_data.config import config_to_dict, load_config, read_config_file
from irdp_data.errors import (
    AmbiguousStreamError,
    BadValueError,
    DatasetError,
    IrdpError,
    MissingStreamError,
    TimestampError,
    UnsupportedFormatError,
)
from irdp_data.ingest_config import DATA_FIELDS, IngestConfig, parse_image_size
from irdp_data.sync import GridSync, StampCleaner, StampRefusal

__all__ = [
    "HELP",
    "add_arguments",
    "run",
    "IngestReport",
    "StreamChoice",
    "ingest_file",
    "ingest_files",
    "resolve_config",
    "select_streams",
    "source_digest",
    "source_size",
]

HELP = "recordings (.mcap, ROS 2 bag dirs, ROS 1 .bag) -> synchronized Zarr dataset, one episode each"

_COMMAND_WORDS = ("cmd", "command", "desired", "target", "goal")
_KINDS = ("camera", "wrench", "pose")


# --------------------------------------------------------------------------------------------
# Results


@dataclass
class IngestReport:
    """What happened to one input."""

    source: str
    status: str  # "ingested", "skipped" or "failed"
    message: str = ""  # the one-line summary or error
    n_steps: int = 0
    episode: int | None = None  # index in the dataset
    seconds: float = 0.0
    warnings: list[str] = field(default_factory=list)
    provenance: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class StreamChoice:
    """The topics one recording's streams come from."""

    topics: dict[str, str]  # kind -> topic
    msgtypes: dict[str, str]  # kind -> message type
    notes: tuple[str, ...] = ()  # how an automatic choice was made, announced to the user


# --------------------------------------------------------------------------------------------
# Sources and topics


def _source_files(path: Path) -> list[Path]:
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]


def source_size(path: str | Path) -> int:
    """Bytes of a file, or of all files of a bag directory."""
    return sum(f.stat().st_size for f in _source_files(Path(path)))


def source_digest(path: str | Path) -> tuple[str, int]:
    """(sha256 hex, size in bytes) of a file, or of a bag directory's files (names and contents)."""
    path = Path(path)
    files = _source_files(path)
    h = hashlib.sha256()
    size = 0
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode() + b"\0")
        with open(f, "rb") as fh:
            while chunk := fh.read(1 << 22):
                h.update(chunk)
                size += len(chunk)
    return h.hexdigest(), size


def _is_command(topic: str) -> bool:
    name = topic.lower()
    return any(word in name for word in _COMMAND_WORDS)


def select_streams(recording: Any, cfg: IngestConfig) -> StreamChoice:
    """Pick the camera / wrench / pose topics of a recording (by type, or as the config says)."""
    from irdp_data.messages import stream_kinds

    file = str(recording.path)
    topics = {t.name: t for t in recording.topics}
    kinds = {name: stream_kinds(t.msgtype) for name, t in topics.items()}
    wanted = [k for k in _KINDS if not (k == "camera" and cfg.no_camera)]
    chosen: dict[str, str] = {}
    notes: list[str] = []
    for kind in wanted:
        flag = f"--{kind}-topic"
        explicit = getattr(cfg, f"{kind}_topic")
        of_kind = sorted(n for n, k in kinds.items() if kind in k and topics[n].count > 0)
        if explicit is not None:
            if explicit not in topics:
                raise MissingStreamError(
                    f"no {kind} topic {explicit} in the recording (its {kind} topics: {of_kind or 'none'})",
                    file=file,
                    topic=explicit,
                )
            if kind not in kinds[explicit]:
                raise MissingStreamError(
                    f"{flag} {explicit} has type {topics[explicit].msgtype}, not a {kind} type", file=file, topic=explicit
                )
            chosen[kind] = explicit
            continue
        candidates = of_kind
        if kind == "pose":
            tf = [n for n in of_kind if topics[n].msgtype == "tf2_msgs/msg/TFMessage"]
            # /tf carries many frames: it is a pose stream only when the TCP's child frame is named.
            tf_dynamic = [n for n in tf if n != "/tf_static"]  # static transforms are read with /tf
            candidates = tf_dynamic if (cfg.pose_child_frame and tf_dynamic) else [n for n in of_kind if n not in tf]
            if len(candidates) > 1:
                measured = [n for n in candidates if not _is_command(n)]
                if len(measured) == 1:
                    passed = sorted(set(candidates) - set(measured))
                    notes.append(f"pose: chose {measured[0]} (measured) over command topic(s) {', '.join(passed)}")
                    candidates = measured
            if not candidates and tf:
                raise MissingStreamError(
                    f"no pose topic; pose is only in {', '.join(tf)}: use --pose-topic {tf[0]} --pose-child-frame FRAME",
                    file=file,
                )
        if not candidates:
            foreign = sorted({t.encoding for t in topics.values() if not t.decodable})
            if foreign:
                raise UnsupportedFormatError(
                    f"no {kind} stream in a ROS encoding; unsupported message encoding {', '.join(foreign)} "
                    "(expected ROS 2 CDR or ROS 1)",
                    file=file,
                )
            hint = " (use --no-camera for force-only recordings)" if kind == "camera" else ""
            have = ", ".join(f"{n} [{t.msgtype}]" for n, t in sorted(topics.items())) or "none"
            raise MissingStreamError(f"no {kind} stream{hint}; topics: {have}", file=file)
        if len(candidates) > 1:
            raise AmbiguousStreamError(
                f"{len(candidates)} {kind} topics: {', '.join(candidates)}; choose one with {flag}", file=file
            )
        chosen[kind] = candidates[0]
    for kind, name in chosen.items():
        if not topics[name].decodable:
            raise UnsupportedFormatError(
                f"unsupported message encoding {topics[name].encoding!r} (expected ROS 2 CDR or ROS 1)",
                file=file,
                topic=name,
            )
    if "pose" in chosen and topics[chosen["pose"]].msgtype == "tf2_msgs/msg/TFMessage" and not cfg.pose_child_frame:
        raise MissingStreamError(
            f"pose topic {chosen['pose']} is a TFMessage: name the TCP frame with --pose-child-frame", file=file
        )
    return StreamChoice(
        topics=chosen, msgtypes={k: topics[n].msgtype for k, n in chosen.items()}, notes=tuple(notes)
    )


# --------------------------------------------------------------------------------------------
# One file


def _check_dataset_config(writer: Any, cfg: IngestConfig) -> None:
    """Every episode of a dataset shares the settings that change what is stored."""
    resolved = config_to_dict(cfg)
    stored = writer.attrs.get("ingest_config")
    if stored is None:
        writer.set_root_attrs(ingest_config=resolved, stiffness_params=resolved["stiffness"])
        return
    for key in DATA_FIELDS:
        if key in stored and stored[key] != resolved[key]:
            raise DatasetError(
                f"{writer.target}: dataset was ingested with {key}={stored[key]}, got {key}={resolved[key]}"
            )


def _exit_with_parent(parent_pid: int) -> None:
    """Worker initializer: leave when the ingest process dies (even by kill -9).

    A pool worker holds both ends of its task pipe, so it never sees EOF from a dead parent and
    would otherwise wait forever, keeping the parent's stdout/stderr open.
    """
    import threading

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="irdp-parent-watch").start()


class _Compressed(NamedTuple):
    """A CompressedImage as the fast parser gives it: all that decoding needs."""

    fmt: str
    data: Any  # memoryview into the message's bytes
    t_ns: int  # header stamp, for error messages


def _decode_frame(handle: Any, size_wh: tuple[int, int] | None, file: str, topic: str) -> np.ndarray:
    """In a decoding thread: one camera frame (a _Compressed or a message object) -> RGB uint8, resized."""
    from irdp_data.images import decode_compressed, decode_image, resize_rgb
    from irdp_data.messages import has_header, stamp_ns

    if isinstance(handle, _Compressed):
        return decode_compressed(handle.fmt, handle.data, size_wh, file=file, topic=topic, t_ns=handle.t_ns)
    if hasattr(handle, "format"):
        t_ns = stamp_ns(handle) if has_header(handle) else None
        return decode_compressed(handle.format, handle.data, size_wh, file=file, topic=topic, t_ns=t_ns)
    rgb = decode_image(handle, file=file, topic=topic)
    return resize_rgb(rgb, size_wh) if size_wh else rgb


class _FrameDecoder:
    """Decodes (and resizes) the camera frames the grid uses on worker threads, in order.

    Threads, not processes: OpenCV releases the GIL for the decode and the resize, which is
    nearly all of a frame's cost, and threads need no pickling of JPEG bytes and pixels and no
    interpreter start-up per worker. Memory is bounded: at most `max_pending` frames are in
    flight or waiting to be written.
    """

    def __init__(self, workers: int, size_wh: tuple[int, int] | None, file: str, topic: str) -> None:
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="irdp-decode")
        self._size = size_wh
        self._file, self._topic = file, topic
        self._futures: dict[int, Future] = {}
        self.max_pending = 4 * workers + 4

    def submit(self, frame_id: int, handle: Any) -> None:
        self._futures[frame_id] = self._pool.submit(_decode_frame, handle, self._size, self._file, self._topic)

    @property
    def pending(self) -> int:
        return len(self._futures)

    def ready(self, frame_ids: np.ndarray) -> bool:
        return self._futures[int(frame_ids[-1])].done()  # decodes finish roughly in submission order

    def frames(self, frame_ids: np.ndarray) -> np.ndarray:
        """(n, H, W, 3) uint8 for the given ids (waits); frames older than the last are released."""
        images = np.stack([self._futures[int(i)].result() for i in frame_ids])
        last = int(frame_ids[-1])
        for fid in [f for f in self._futures if f < last]:
            del self._futures[fid]
        return images

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _physics(batch: Any, cfg: IngestConfig, wrench_frame: str) -> dict[str, np.ndarray]:
    """Grid rows -> contract rows: sign, TCP <-> world wrench, stiffness, virtual target."""
    from irdp_data.compliance import adaptive_stiffness, virtual_target
    from irdp_data.frames import wrench_tcp_to_world, wrench_world_to_tcp

    wrench = cfg.wrench_sign * batch.wrench
    if wrench_frame == "tcp":
        w_tcp, w_world = wrench, wrench_tcp_to_world(wrench, batch.tcp_quat)
    else:
        w_tcp, w_world = wrench_world_to_tcp(wrench, batch.tcp_quat), wrench
    k = adaptive_stiffness(w_world[:, :3], cfg.stiffness)
    return {
        "timestamp": batch.t_ns.astype(np.float64) * 1e-9,
        "tcp_pos": batch.tcp_pos,
        "tcp_quat": batch.tcp_quat,
        "wrench_tcp": w_tcp,
        "wrench_world": w_world,
        "stiffness": k,
        "virtual_target": virtual_target(batch.tcp_pos, w_world[:, :3], k),
    }


class _Feeder:
    """Chosen connections' raw messages -> checked samples -> StampCleaner per stream -> GridSync.

    One bound handler per connection, no per-message generators or numpy calls: this loop runs
    once per message (1.5 kHz of wrench and pose in a typical recording) on the thread that
    reads. Standard WrenchStamped / PoseStamped / CompressedImage connections are parsed with
    the readers' struct-based parsers; anything else (and any message those decline) goes
    through the generic deserializer and `irdp_data.messages`, with the same checks after.
    """

    _FAST_KIND = {"wrench": "wrench", "pose": "pose", "camera": "image"}  # stream -> fast parser kind

    def __init__(
        self, choice: StreamChoice, cfg: IngestConfig, file: str, sync: Any, tf_chain: _TfChain | None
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
        self._offset = {k: round(getattr(cfg, f"{k}_offset_s") * 1e9) for k in _KINDS}
        self.kinds: dict[str, list[str]] = {}  # topic -> streams (or "tf_static") it feeds
        for kind, topic in choice.topics.items():
            self.kinds.setdefault(topic, []).append(kind)
        if self.tf is not None and self.tf.static_topic:
            self.kinds.setdefault(self.tf.static_topic, []).append("tf_static")

    def bind(self, readers: list[Any]) -> dict[Any, Callable[[Any, int], None]]:
        """Connection key -> handler(bytes, log_t_ns), for the readers of `self.kinds`' topics."""
        from irdp_data.readers import STANDARD_KIND

        handlers = {}
        for r in readers:
            kinds = self.kinds[r.topic]
            fast_kind = STANDARD_KIND.get(r.msgtype) if r.fast is not None else None
            if len(kinds) == 1 and fast_kind is not None and fast_kind == self._FAST_KIND.get(kinds[0]) and not (kinds[0] == "pose" and self.tf):
                handlers[r.key] = getattr(self, f"_fast_{kinds[0]}")(r)
            else:
                handlers[r.key] = self._generic(r, kinds)
        return handlers

    # -- per connection handlers -----------------------------------------------------------
    # A message the struct parser does not take (it returns None) goes the generic way.
    def _fast_wrench(self, r: Any) -> Callable[[Any, int], None]:
        parse, slow, topic, add = r.fast, self._generic(r, ["wrench"]), r.topic, self._wrench

        def handle(data: Any, log_t_ns: int) -> None:
            v = parse(data)
            if v is None:
                slow(data, log_t_ns)
            else:
                add(v[0], v[1], topic)

        return handle

    def _fast_pose(self, r: Any) -> Callable[[Any, int], None]:
        parse, slow, topic, add = r.fast, self._generic(r, ["pose"]), r.topic, self._pose

        def handle(data: Any, log_t_ns: int) -> None:
            v = parse(data)
            if v is None:
                slow(data, log_t_ns)
            else:
                add(v[0], v[1], v[2], topic)

        return handle

    def _fast_camera(self, r: Any) -> Callable[[Any, int], None]:
        parse, slow, add = r.fast, self._generic(r, ["camera"]), self._frame

        def handle(data: Any, log_t_ns: int) -> None:
            v = parse(data)
            if v is None:
                slow(data, log_t_ns)
            else:
                add(v[0], _Compressed(v[1], v[2], v[0]))

        return handle

    def _generic(self, r: Any, kinds: list[str]) -> Callable[[Any, int], None]:
        decode, topic, m = r.decode, r.topic, self._m

        def handle(data: Any, log_t_ns: int) -> None:
            msg = decode(data, log_t_ns)
            for kind in kinds:
                if kind == "camera":
                    self._frame(m.stamp_ns(msg), msg)
                elif kind == "wrench":
                    t = m.stamp_ns(msg)
                    self._wrench(t, m.wrench6(msg).tolist(), topic)  # plain floats: numpy per sample costs more
                elif kind == "pose":
                    self._pose_msg(msg, topic)
                else:
                    assert self.tf is not None
                    self.tf.update(msg, m, static=True)

        return handle

    # -- checks, then the cleaners and the grid ---------------------------------------------
    def _frame(self, stamp_ns: int, handle: Any) -> None:
        for t_ns, h in self.cleaners["camera"].push(stamp_ns + self._offset["camera"], handle):
            self.sync.add_frame(t_ns, h)

    def _wrench(self, stamp_ns: int, w: Any, topic: str) -> None:
        t = stamp_ns + self._offset["wrench"]
        if not math.isfinite(sum(w)):  # any NaN or inf makes the sum non-finite
            raise BadValueError(f"non-finite wrench {list(w)}", file=self.file, topic=topic, t_ns=t)
        for t_ns, value in self.cleaners["wrench"].push(t, w):
            self.sync.add_wrench(t_ns, value)

    def _pose_msg(self, msg: Any, topic: str) -> None:
        if self.tf is not None:
            found = self.tf.update(msg, self._m)
            if found is None:
                return
            self._pose(*found, topic)
        else:
            pos_a, quat_a = self._m.pose7(msg)
            self._pose(self._m.stamp_ns(msg), pos_a.tolist(), quat_a.tolist(), topic)

    def _pose(self, stamp_ns: int, pos: Any, quat: Any, topic: str) -> None:
        t = stamp_ns + self._offset["pose"]
        qx, qy, qz, qw = quat
        norm = math.hypot(qx, qy, qz, qw)
        if not (math.isfinite(sum(pos)) and math.isfinite(norm) and norm > 1e-6):
            raise BadValueError(f"invalid pose {list(pos)} {list(quat)}", file=self.file, topic=topic, t_ns=t)
        for t_ns, (p, q) in self.cleaners["pose"].push(t, (pos, (qx / norm, qy / norm, qz / norm, qw / norm))):
            self.sync.add_pose(t_ns, p, q)

    def finish(self) -> None:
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


class _TfChain:
    """Pose of one frame from /tf: the chain of transforms from `root` down to `child`.

    Keeps the newest transform of every edge and, whenever an edge changes and the chain reaches
    `root`, composes root <- ... <- child; the stamp is the newest stamp on the chain.
    """

    def __init__(self, child: str, root: str, static_topic: str | None) -> None:
        self.child = child.lstrip("/")
        self.root = root.lstrip("/")
        self.static_topic = static_topic
        self.edges: dict[str, tuple[str, int, Any, Any]] = {}  # child -> (parent, stamp, pos, quat)
        self.last_ns: int | None = None

    @classmethod
    def for_recording(cls, rec: Any, choice: StreamChoice, cfg: IngestConfig) -> _TfChain | None:
        """The chain for a /tf pose stream; without pose_parent_frame, the root is found by a first
        pass over the TF topics alone (small next to images)."""
        if choice.msgtypes.get("pose") != "tf2_msgs/msg/TFMessage":
            return None
        topic = choice.topics["pose"]
        static = "/tf_static" if topic == "/tf" and any(t.name == "/tf_static" for t in rec.topics) else None
        child = (cfg.pose_child_frame or "").lstrip("/")
        root = cfg.pose_parent_frame
        if root is None:
            parents: dict[str, str] = {}
            for raw in rec.messages([t for t in (topic, static) if t]):
                for tr in raw.msg.transforms:
                    parents[str(tr.child_frame_id).lstrip("/")] = str(tr.header.frame_id).lstrip("/")
            if child not in parents:
                raise MissingStreamError(f"no transform with child frame {child!r}", file=str(rec.path), topic=topic)
            root, seen = child, set()
            while root in parents and root not in seen:
                seen.add(root)
                root = parents[root]
        return cls(child, root, static)

    def update(self, msg: Any, m: Any, static: bool = False) -> tuple[int, list[float], list[float]] | None:
        from irdp_data.frames import compose_poses

        touched = False
        for tr in msg.transforms:
            child = str(tr.child_frame_id).lstrip("/")
            pos, quat = m.pose7(tr)
            stamp = -1 if static else m.stamp_ns(tr)  # static edges never set the stamp
            self.edges[child] = (str(tr.header.frame_id).lstrip("/"), stamp, pos, quat)
            touched = True
        if not touched or self.child not in self.edges:
            return None
        frame, stamp_ns = self.child, -1
        pos, quat = np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])
        seen = set()
        while frame != self.root and frame in self.edges and frame not in seen:
            seen.add(frame)
            parent, stamp, p, q = self.edges[frame]
            pos, quat = compose_poses(p, q, pos, quat)
            stamp_ns = max(stamp_ns, stamp)
            frame = parent
        if frame != self.root or stamp_ns < 0 or stamp_ns == self.last_ns:
            return None  # the chain is not complete yet, or nothing on it changed
        self.last_ns = stamp_ns
        return stamp_ns, pos.tolist(), quat.tolist()


def ingest_file(
    path: str | Path,
    writer: Any,
    cfg: IngestConfig,
    *,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    progress_position: int = 0,
) -> IngestReport:
    """Ingest one recording as one new episode of `writer` (a DatasetWriter held open).

    Returns an IngestReport ("ingested" or "skipped" when the same sha256 is already stored);
    raises an IrdpError for bad input, after the store has rolled the episode back.
    """
    from tqdm import tqdm

    from irdp_data.readers import RecordingWarning, open_recording

    t_start = time.perf_counter()
    path = Path(path)
    file = str(path)
    say = log or (lambda text: tqdm.write(text, file=sys.stderr))
    if not path.exists():
        raise MissingStreamError("no such file or directory", file=file)
    # Only a source of the same size can be a re-ingest: hash first then; otherwise hash on a
    # side thread while the ingest runs (hashlib releases the GIL; a 1.5 GB file takes ~1 s).
    size = source_size(path)
    hasher = ThreadPoolExecutor(max_workers=1, thread_name_prefix="irdp-sha256")
    digest = hasher.submit(source_digest, path)
    hasher.shutdown(wait=False)
    if any(ep.get("size_bytes", size) == size for ep in writer.attrs["episodes"]):
        sha256 = digest.result()[0]
        for index, ep in enumerate(writer.attrs["episodes"]):
            if ep.get("sha256") == sha256:
                msg = f"skipped {file}: already in {writer.target} as episode {index} (sha256 {sha256[:12]})"
                return IngestReport(file, "skipped", msg, episode=index, seconds=time.perf_counter() - t_start)
    _check_dataset_config(writer, cfg)
    warnings: list[str] = []

    def warn(text: str) -> None:
        warnings.append(text)
        say(f"warning: {file}: {text}")

    with warnings_module.catch_warnings():
        warnings_module.simplefilter("ignore", RecordingWarning)  # announced below, once
        rec = open_recording(path)
    with rec:
        for text in rec.warnings:  # the reader's own lines name the file already
            warnings.append(text)
            say(f"warning: {text}")
        choice = select_streams(rec, cfg)
        for note in choice.notes:
            say(f"{file}: {note}")
        camera = "camera" in choice.topics
        wrench_frame = cfg.wrench_frame
        if wrench_frame is None:
            from irdp_data.messages import wrench_frame_is_base

            wrench_frame = "world" if wrench_frame_is_base(choice.msgtypes["wrench"]) else "tcp"
        sync = GridSync(cfg.rate_hz, camera=camera, wrench_mean_ns=round(cfg.wrench_mean_s * 1e9))
        feeder = _Feeder(choice, cfg, file, sync, _TfChain.for_recording(rec, choice, cfg))
        readers = rec.readers(list(feeder.kinds))
        handlers = feeder.bind(readers)
        topic_of = {r.key: r.topic for r in readers}
        cleaners = feeder.cleaners
        decoder = _FrameDecoder(cfg.decode_threads, cfg.image_size, file, choice.topics.get("camera", "")) if camera else None
        waiting: deque[Any] = deque()  # grid batches whose frames are still being decoded

        def drain(ep: Any, final: bool = False) -> None:
            while (batch := sync.pop_ready()) is not None:
                if decoder is not None:
                    for fid, msg in batch.new_frames.items():
                        decoder.submit(fid, msg)
                    batch.new_frames = {}
                waiting.append(batch)
            # Write in order; wait for decodes only when too many frames are in flight.
            while waiting and (
                final or decoder is None or decoder.pending > decoder.max_pending or decoder.ready(waiting[0].frame_ids)
            ):
                batch = waiting.popleft()
                rows = _physics(batch, cfg, wrench_frame)
                if decoder is not None:
                    rows["camera0_rgb"] = decoder.frames(batch.frame_ids)
                ep.append(rows)

        provenance = {
            "source": str(path.resolve()),
            "sha256": None,  # filled in before the commit
            "size_bytes": size,
            "format": rec.format,
            "topics": dict(choice.topics),
            "msgtypes": dict(choice.msgtypes),
            "pose_child_frame": cfg.pose_child_frame,
            "wrench_frame_in_source": wrench_frame,
            "ingest_config": config_to_dict(cfg),
            "ingested_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        duration_s = max((rec.end_ns - rec.start_ns) * 1e-9, 0.0)
        bar = tqdm(
            total=round(duration_s, 1), unit="s", desc=path.name[:30], disable=not progress,
            leave=False, position=progress_position, bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s",
        )  # fmt: skip
        key: Any = None  # the connection being handled, to name its topic in a stamp error
        start_ns = rec.start_ns  # a property that costs rosbags a scan of its index
        try:
            with writer.episode(provenance) as ep:
                for n, (key, log_t_ns, data) in enumerate(rec.raw_by_conn(readers)):
                    handlers[key](data, log_t_ns)
                    if n % 1024 == 0:  # ~0.7 s of a typical recording: grid rows in batches of ~7
                        drain(ep)
                        bar.update(round((log_t_ns - start_ns) * 1e-9, 1) - bar.n)
                key = None
                feeder.finish()
                drain(ep, final=True)
                _check_streams(file, choice, cleaners, sync)
                report = _sync_report(cfg, choice, cleaners, sync)
                for kind, st in report["streams"].items():
                    _announce_repairs(warn, choice.topics[kind], st)
                ep.provenance.update(
                    sha256=digest.result()[0],
                    sync_report=report,
                    rates_hz={k: s["rate_hz"] for k, s in report["streams"].items()},
                    warnings=list(warnings),
                )
        except StampRefusal as err:
            topic = topic_of.get(key) or choice.topics.get(err.kind or "")
            raise TimestampError(err.reason, file=file, topic=topic, t_ns=err.t_ns) from None
        finally:
            bar.close()
            if decoder is not None:
                decoder.close()
    n_steps = sync.rows_emitted
    episode = int(writer.attrs["n_episodes"]) - 1
    rates = ", ".join(f"{k} {choice.topics[k]} ({report['streams'][k]['rate_hz']:.0f} Hz)" for k in choice.topics)
    msg = f"ingested {file}: episode {episode}, {n_steps} steps ({n_steps / cfg.rate_hz:.1f} s at {cfg.rate_hz:g} Hz); {rates}"
    prov = writer.attrs["episodes"][episode]
    return IngestReport(file, "ingested", msg, n_steps, episode, time.perf_counter() - t_start, warnings, prov)


def _check_streams(file: str, choice: StreamChoice, cleaners: dict[str, Any], sync: Any) -> None:
    for kind, cleaner in cleaners.items():
        if cleaner.stats.kept < 2:
            raise MissingStreamError(
                f"{kind} stream has {cleaner.stats.kept} usable message(s): too short to ingest",
                file=file,
                topic=choice.topics[kind],
            )
    if sync.rows_emitted < 2:
        raise MissingStreamError(
            f"the streams overlap for less than one grid step ({sync.rows_emitted} row): too short to ingest",
            file=file,
        )


def _sync_report(cfg: IngestConfig, choice: StreamChoice, cleaners: dict[str, Any], sync: Any) -> dict[str, Any]:
    report: dict[str, Any] = {
        "grid": {
            "rate_hz": cfg.rate_hz,
            "rows": sync.rows_emitted,
            "t_start_ns": sync.t0_ns,
            "t_end_ns": sync.t0_ns + (sync.rows_emitted - 1) * sync.period_ns,
        },
        "streams": {kind: {"topic": choice.topics[kind], **c.stats.report()} for kind, c in cleaners.items()},
    }
    if "camera" in choice.topics:
        report["camera"] = sync.camera_report()
    return report


def _announce_repairs(warn: Callable[[str], None], topic: str, st: dict[str, Any]) -> None:
    if st["reordered"]:
        warn(
            f"topic {topic}: {st['reordered']} header stamps arrived out of order (up to "
            f"{st['max_lateness_ms']:.1f} ms late) and were put back in stamp order"
        )
    if st["duplicates_dropped"]:
        warn(f"topic {topic}: {st['duplicates_dropped']} repeated header stamps dropped (first message kept)")


# --------------------------------------------------------------------------------------------
# Many files


def _stage_worker(path: str, target: str, cfg: IngestConfig, position: int) -> tuple[IngestReport | IrdpError, str | None]:
    """In a worker process: ingest one file into a private dataset beside the target.

    Returns (report, stage folder) or (the error, None); IrdpErrors pickle as their one line.
    """
    from irdp_data.store import DatasetWriter, open_dataset

    stage = Path(target).parent / f".{Path(target).name}.stage-{uuid.uuid4().hex[:8]}"
    try:
        if (Path(target) / "zarr.json").is_file():
            sha256, _ = source_digest(path)
            known = [ep.get("sha256") for ep in open_dataset(target).attrs.get("episodes", [])]
            if sha256 in known:
                msg = f"skipped {path}: already in {target} as episode {known.index(sha256)} (sha256 {sha256[:12]})"
                return IngestReport(path, "skipped", msg, episode=known.index(sha256)), None
        with DatasetWriter(stage) as w:
            report = ingest_file(path, w, cfg, progress_position=position)
        return report, str(stage)
    except IrdpError as err:
        _remove_stage(stage)
        return err, None


def _remove_stage(stage: Path) -> None:
    shutil.rmtree(stage, ignore_errors=True)
    stage.with_name(f".{stage.name}.lock").unlink(missing_ok=True)


def ingest_files(
    paths: list[str | Path], out: str | Path, cfg: IngestConfig, *, progress: bool = True
) -> list[IngestReport]:
    """Ingest several recordings into `out`, one episode each, `cfg.jobs` at a time.

    With jobs > 1 each file is ingested by a worker process into a private dataset, which is then
    copied into `out` under its lock (the only serialised part). A bad file raises its IrdpError
    (episodes committed before it stay) unless cfg.skip_bad: then it is reported as "failed"
    and the batch carries on.
    """
    from irdp_data.store import DatasetWriter

    resolved = config_to_dict(cfg)
    root = {"ingest_config": resolved, "stiffness_params": resolved["stiffness"]}
    reports: list[IngestReport] = []

    def done(result: IngestReport | IrdpError, source: str) -> None:
        if isinstance(result, IrdpError):
            if not cfg.skip_bad:
                raise result
            result = IngestReport(source, "failed", str(result))
        reports.append(result)
        print(f"failed: {result.message}" if result.status == "failed" else result.message, flush=True)

    if cfg.jobs == 1:
        with DatasetWriter(out, root_attrs=root) as writer:
            for p in paths:
                try:
                    result: IngestReport | IrdpError = ingest_file(p, writer, cfg, progress=progress)
                except IrdpError as err:
                    result = err
                done(result, str(p))
        return reports
    from concurrent.futures import ProcessPoolExecutor, as_completed  # here: only --jobs > 1 needs processes

    with ProcessPoolExecutor(max_workers=cfg.jobs, initializer=_exit_with_parent, initargs=(os.getpid(),)) as pool:
        futures = {pool.submit(_stage_worker, str(p), str(out), cfg, i % cfg.jobs): str(p) for i, p in enumerate(paths)}
        try:
            for fut in as_completed(futures):
                result, stage = fut.result()
                if stage is not None:
                    try:
                        result = _commit_stage(Path(stage), out, root, result)
                    except IrdpError as err:
                        result = err
                    finally:
                        _remove_stage(Path(stage))
                done(result, futures[fut])
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
    return reports


def _commit_stage(stage: Path, out: str | Path, root: dict[str, Any], report: IngestReport) -> IngestReport:
    """Copy a worker's one-episode dataset into `out` under its lock."""
    from irdp_data.store import DatasetWriter, copy_episode, open_dataset

    src = open_dataset(stage)
    with DatasetWriter(out, root_attrs=root) as writer:
        if writer.has_source(src.episode_info(0)["sha256"]):  # another ingest committed it meanwhile
            return dataclasses.replace(report, status="skipped", message=f"skipped {report.source}: already in {out}")
        _check_dataset_config(writer, load_config(IngestConfig, None, root["ingest_config"]))
        copy_episode(src, 0, writer)
        episode = int(writer.attrs["n_episodes"]) - 1
    message = report.message.replace(f"episode {report.episode}", f"episode {episode}", 1)
    return dataclasses.replace(report, episode=episode, message=message)


# --------------------------------------------------------------------------------------------
# Command line


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", metavar="RECORDING", help=".mcap file, ROS 2 bag directory or ROS 1 .bag")
    p.add_argument("--out", "-o", required=True, metavar="DATASET", help="Zarr dataset to create or append to")
    p.add_argument("--config", metavar="FILE", help="YAML/TOML file with any of the options below (flags override it)")
    g = p.add_argument_group("streams")
    g.add_argument("--camera-topic", help="camera topic (CompressedImage or Image) when there are several")
    g.add_argument("--wrench-topic", help="WrenchStamped topic when there are several")
    g.add_argument("--pose-topic", help="PoseStamped / TransformStamped / /tf topic when there are several")
    g.add_argument("--pose-child-frame", help="with a /tf pose topic: the TCP's child_frame_id")
    g.add_argument("--pose-parent-frame", help="with /tf: the world/base frame (default: the root of the TF tree)")
    g.add_argument("--no-camera", action="store_true", default=None, help="force-only recording: store no images")
    g = p.add_argument_group("synchronization")
    g.add_argument("--rate", dest="rate_hz", type=float, help="grid rate in Hz (default 10)")
    g.add_argument("--camera-offset", dest="camera_offset_s", type=float, metavar="S", help="seconds added to camera stamps")
    g.add_argument("--wrench-offset", dest="wrench_offset_s", type=float, metavar="S", help="seconds added to wrench stamps")
    g.add_argument("--pose-offset", dest="pose_offset_s", type=float, metavar="S", help="seconds added to pose stamps")
    g.add_argument("--wrench-mean", dest="wrench_mean_s", type=float, metavar="S",
                   help="causal mean window over the wrench (default 0: plain interpolation)")  # fmt: skip
    g.add_argument("--max-gap", dest="max_gap_s", type=float, metavar="S",
                   help="refuse a stream whose stamps jump by more than this (default 0.5)")  # fmt: skip
    g.add_argument("--reorder-window", dest="reorder_window_s", type=float, metavar="S",
                   help="put stamps arriving up to this late back in order (default 0.1)")  # fmt: skip
    g = p.add_argument_group("values")
    g.add_argument("--image-size", metavar="WxH", help="resize stored images, e.g. 320x240 (default: as recorded)")
    g.add_argument("--wrench-sign", type=int, choices=(1, -1),
                   help="-1 for sensors that report the force the robot applies (stored: force on the TCP)")  # fmt: skip
    g.add_argument("--wrench-frame", choices=("tcp", "world"),
                   help="frame the sensor reports in (default: tcp, world for FrankaState)")  # fmt: skip
    g.add_argument("--f-min", dest="f_min_n", type=float, help="adaptive stiffness: force [N] below which k = k_max (0.5)")
    g.add_argument("--f-max", dest="f_max_n", type=float, help="force [N] above which k = k_min (5)")
    g.add_argument("--k-min", dest="k_min_n_per_m", type=float, help="lowest stiffness [N/m] (200)")
    g.add_argument("--k-max", dest="k_max_n_per_m", type=float, help="highest stiffness [N/m] (10000)")
    g.add_argument("--k-high", dest="k_high_n_per_m", type=float, help="stiffness across the force [N/m] (10000)")
    g = p.add_argument_group("batch")
    g.add_argument("--jobs", "-j", type=int, help="files ingested in parallel processes (default 1)")
    g.add_argument("--decode-threads", type=int, help="image decoding threads per file (default 2)")
    g.add_argument("--skip-bad", action="store_true", default=None, help="carry on past bad files, report them at the end")
    g.add_argument("--no-progress", action="store_true", help="no progress bars")


_STIFFNESS_FLAGS = ("f_min_n", "f_max_n", "k_min_n_per_m", "k_max_n_per_m", "k_high_n_per_m")


def resolve_config(args: argparse.Namespace) -> IngestConfig:
    """The config file's values, then the flags the user gave (stiffness keys merged)."""
    data = read_config_file(args.config) if args.config else {}
    fields = {f.name for f in dataclasses.fields(IngestConfig)}
    for name in fields - {"stiffness", "image_size"}:
        value = getattr(args, name, None)
        if value is not None:
            data[name] = value
    if args.image_size is not None:
        data["image_size"] = parse_image_size(args.image_size)
    elif isinstance(data.get("image_size"), str):
        data["image_size"] = parse_image_size(data["image_size"])
    stiffness = {k: getattr(args, k) for k in _STIFFNESS_FLAGS if getattr(args, k) is not None}
    if stiffness:
        data["stiffness"] = {**data.get("stiffness", {}), **stiffness}
    return load_config(IngestConfig, None, data)


def run(args: argparse.Namespace) -> int:
    cfg = resolve_config(args)
    t0 = time.perf_counter()
    reports = ingest_files(args.inputs, args.out, cfg, progress=not args.no_progress and sys.stderr.isatty())
    counts = {s: sum(r.status == s for r in reports) for s in ("ingested", "skipped", "failed")}
    steps = sum(r.n_steps for r in reports)
    print(
        f"{args.out}: {counts['ingested']} ingested ({steps} steps), {counts['skipped']} skipped, "
        f"{counts['failed']} failed in {time.perf_counter() - t0:.1f} s"
    )
    failed = [r for r in reports if r.status == "failed"]
    for r in failed:
        print(f"  failed: {r.message}", file=sys.stderr)
    return 1 if failed else 0
