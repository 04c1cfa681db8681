"""Log a raw recording (MCAP, ROS 2 bag, ROS 1 bag): every topic at its native rate.

Each decodable topic gets, on the TIME timeline (the recorder's log time):
- its data: camera frames (`camera/<topic>`, JPEG/PNG passed through undecoded), wrench
  (`streams/<topic>/force_n`, `torque_nm`, |f| with f_min / f_max), pose (`world/poses/<topic>`
  frame + `world/paths/<topic>` path, `streams/<topic>/position_m`); TFMessage topics one pose per
  child frame;
- its timing: `streams/<topic>/timing/interval_ms`, the interval between consecutive header
  stamps (log times for messages without a header), one row per message (the first is NaN), and
  `streams/<topic>/timing/flagged` points on the messages that are a gap (interval above
  gap_factor times the topic's median), a repeated stamp, a stamp going back, or (cameras) a
  repeated frame; each flagged message is also a line in the `events` log.
Data is sent in blocks (`send_columns`), so memory stays bounded on long recordings; the timing
is sent at the end, when each topic's median interval is known.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data import messages as msgs
from irdp_data.compliance import StiffnessParams
from irdp_data.errors import ConfigError, MissingStreamError
from irdp_data.images import decode_image
from irdp_data.readers.base import RawMessage
from viewer import entities as ent
from viewer.series import (
    AXIS_COLORS,
    IMAGE_BLOCK_BYTES,
    blob_array,
    send_force_norm,
    send_series,
    send_thresholds,
    time_indexes,
)

__all__ = [
    "RecordingViewOptions",
    "StreamPlan",
    "RecordingPlan",
    "StreamSummary",
    "plan_recording",
    "log_recording_file",
    "log_recording",
    "flag_timing",
]

_MAX_PATH_POINTS = 20_000  # the static pose path is decimated to this many points
_TF = "tf2_msgs/msg/TFMessage"
_TRANSFORM = "geometry_msgs/msg/TransformStamped"


@dataclass(frozen=True)
class RecordingViewOptions:
    """What counts as a gap, and how much is buffered before a block is sent."""

    gap_factor: float = 2.0  # an interval above gap_factor x the topic's median interval is a gap
    block_rows: int = 20_000  # data rows of one topic buffered before they are sent
    block_bytes: int = IMAGE_BLOCK_BYTES  # image bytes of one topic buffered before they are sent
    params: StiffnessParams = StiffnessParams()  # f_min / f_max drawn under each wrench's |f|

    def __post_init__(self) -> None:
        if not self.gap_factor > 1.0:
            raise ConfigError(f"gap_factor: expected > 1, got {self.gap_factor}")
        if self.block_rows < 1 or self.block_bytes < 1:
            raise ConfigError(f"block_rows, block_bytes: expected >= 1, got {self.block_rows}, {self.block_bytes}")


@dataclass(frozen=True)
class StreamPlan:
    topic: str
    msgtype: str
    count: int
    kinds: tuple[str, ...]  # "camera", "wrench", "pose" (a FrankaState is both wrench and pose)

    @property
    def root(self) -> str:
        return ent.raw_stream_path(self.topic)

    @property
    def camera_entity(self) -> str:
        return f"{ent.CAMERA}/{self.topic.strip('/')}"


@dataclass
class RecordingPlan:
    """The topics a recording's view will show, decided from its topic list before any message is read."""

    path: Path
    streams: list[StreamPlan]
    skipped: list[tuple[str, str]]  # (topic, why): topics that cannot be decoded

    @property
    def n_messages(self) -> int:
        return sum(s.count for s in self.streams)

    def blueprint(self) -> Any:
        from viewer.blueprint import recording_blueprint

        tabs = []
        for s in self.streams:
            plots = []
            if "wrench" in s.kinds:
                plots += [
                    (f"{s.root}/force_n", "force [N]"),
                    (f"{s.root}/torque_nm", "torque [N m]"),
                    (f"{s.root}/force_norm_n", "|f| with f_min / f_max [N]"),
                ]
            if "pose" in s.kinds and s.msgtype != _TF:  # a TFMessage's child frames are streams of their own
                plots.append((f"{s.root}/position_m", "position [m]"))
            plots.append((f"{s.root}/timing", "stamp interval [ms]"))
            tabs.append((s.topic, plots))
        cameras = [s.camera_entity for s in self.streams if "camera" in s.kinds]
        return recording_blueprint(cameras, tabs, has_poses=any("pose" in s.kinds for s in self.streams))


@dataclass
class StreamSummary:
    topic: str
    n_messages: int
    n_gaps: int
    n_repeated_stamps: int
    n_backwards: int
    n_repeated_frames: int
    median_interval_ms: float


def plan_recording(path: str | Path, topics: Sequence[str] | None = None) -> RecordingPlan:
    """Which topics to show and as what; unknown requested topics are a MissingStreamError."""
    from irdp_data.readers import open_recording

    path = Path(path)
    with open_recording(path) as recording:
        infos = {t.name: t for t in recording.topics}
    wanted = list(topics) if topics else sorted(infos)
    for topic in wanted:
        if topic not in infos:
            raise MissingStreamError(
                f"no such topic (topics: {', '.join(sorted(infos)) or 'none'})", file=path, topic=topic
            )
    streams, skipped = [], []
    for topic in wanted:
        info = infos[topic]
        if not info.decodable:
            skipped.append((topic, f"{info.encoding} encoding is not ROS"))
            continue
        kinds = dict.fromkeys(k for mt in (info.msgtypes or (info.msgtype,)) for k in msgs.stream_kinds(mt))
        streams.append(StreamPlan(topic, info.msgtype, info.count, tuple(kinds)))
    return RecordingPlan(path=path, streams=streams, skipped=skipped)


def flag_timing(t_ns: np.ndarray, gap_factor: float) -> tuple[np.ndarray, dict[str, np.ndarray], float]:
    """Intervals [ms] (first NaN), masks of gaps / repeated stamps / backward stamps, and the median [ms].

    The median is over the positive intervals, so a burst of repeats does not make every
    ordinary interval look like a gap.
    """
    t = np.asarray(t_ns, np.int64)
    dt_ms = np.full(len(t), np.nan)
    dt_ms[1:] = np.diff(t) / 1e6
    positive = dt_ms[1:][dt_ms[1:] > 0]
    median = float(np.median(positive)) if len(positive) else float("nan")
    valid = ~np.isnan(dt_ms)
    masks = {
        "gap": valid & (dt_ms > gap_factor * median) if np.isfinite(median) else np.zeros(len(t), bool),
        "repeated stamp": valid & (dt_ms == 0),
        "stamp goes back": valid & (dt_ms < 0),
    }
    return dt_ms, masks, median


# --------------------------------------------------------------------------------------------
# Accumulating one topic while the messages stream by


@dataclass
class _Stream:
    plan: StreamPlan
    log_t: list[int] = field(default_factory=list)  # every message (timing, kept to the end)
    stamp_t: list[int] = field(default_factory=list)  # header stamp, or log time without a header
    repeated_frame: list[bool] = field(default_factory=list)
    # Buffered data rows, each kind with its own log times (a topic may mix message types).
    image_t: list[int] = field(default_factory=list)
    blobs: list[bytes] = field(default_factory=list)
    media_types: list[str] = field(default_factory=list)
    rgb: list[np.ndarray] = field(default_factory=list)
    image_bytes: int = 0
    wrench_t: list[int] = field(default_factory=list)
    wrench: list[np.ndarray] = field(default_factory=list)
    pose_t: list[int] = field(default_factory=list)
    pos: list[np.ndarray] = field(default_factory=list)
    quat: list[np.ndarray] = field(default_factory=list)
    path_points: list[np.ndarray] = field(default_factory=list)  # every pose position, for the path
    last_frame: bytes | None = None
    kinds_by_type: dict[str, frozenset[str]] = field(default_factory=dict)

    @property
    def buffered_rows(self) -> int:
        return len(self.image_t) + len(self.wrench_t) + len(self.pose_t)


def _media_type(fmt: str) -> str:
    return "image/png" if "png" in fmt.lower() else "image/jpeg"


def _add(stream: _Stream, m: Any, recording_path: Path) -> None:
    msg = m.msg
    kinds = stream.kinds_by_type.get(m.msgtype)
    if kinds is None:  # its own type decides what a message feeds (a topic may carry several types)
        kinds = frozenset(msgs.stream_kinds(m.msgtype)) & frozenset(stream.plan.kinds)
        if m.msgtype == _TF:
            kinds -= {"pose"}  # its transforms become streams of their own (_add_tf)
        stream.kinds_by_type[m.msgtype] = kinds
    stream.log_t.append(m.log_t_ns)
    stream.stamp_t.append(msgs.stamp_ns(msg) if msgs.has_header(msg) else m.log_t_ns)
    repeated = False
    if "camera" in kinds:
        stream.image_t.append(m.log_t_ns)
        if hasattr(msg, "format"):  # CompressedImage: passed through, the viewer decodes JPEG / PNG itself
            frame = bytes(msg.data)
            stream.blobs.append(frame)
            stream.media_types.append(_media_type(str(msg.format)))
        else:
            rgb = decode_image(msg, file=recording_path, topic=stream.plan.topic)
            frame = rgb.tobytes()
            stream.rgb.append(rgb)
        repeated = frame == stream.last_frame
        stream.last_frame = frame
        stream.image_bytes += len(frame)
    if "wrench" in kinds:
        stream.wrench_t.append(m.log_t_ns)
        stream.wrench.append(msgs.wrench6(msg))
    if "pose" in kinds:
        p, q = msgs.pose7(msg)
        stream.pose_t.append(m.log_t_ns)
        stream.pos.append(p)
        stream.quat.append(q)
        stream.path_points.append(p)
    stream.repeated_frame.append(repeated)


def _flush(rec: Any, stream: _Stream) -> None:
    """Send the buffered data rows of one topic and empty the buffers (timing stays)."""
    import rerun as rr

    root = stream.plan.root
    if stream.blobs:
        columns = rr.EncodedImage.columns(blob=blob_array(stream.blobs), media_type=stream.media_types)
        rec.send_columns(stream.plan.camera_entity, indexes=time_indexes(stream.image_t), columns=columns)
    if stream.rgb:
        t_ns = np.asarray(stream.image_t, np.int64)
        for shape in {im.shape for im in stream.rgb}:  # one format per set of equal-size frames
            rows = [i for i, im in enumerate(stream.rgb) if im.shape == shape]
            fmt = rr.components.ImageFormat(width=shape[1], height=shape[0], color_model="RGB", channel_datatype="U8")
            columns = rr.Image.columns(
                buffer=blob_array(np.stack([stream.rgb[i] for i in rows])), format=[fmt] * len(rows)
            )
            rec.send_columns(stream.plan.camera_entity, indexes=time_indexes(t_ns[rows]), columns=columns)
    if stream.wrench:
        w, indexes = np.stack(stream.wrench), time_indexes(stream.wrench_t)
        send_series(rec, f"{root}/force_n", indexes, w[:, :3], [f"F{a} [N]" for a in "xyz"], AXIS_COLORS)
        send_series(rec, f"{root}/torque_nm", indexes, w[:, 3:], [f"T{a} [N m]" for a in "xyz"], AXIS_COLORS)
        send_force_norm(
            rec, f"{root}/force_norm_n", np.asarray(stream.wrench_t), np.linalg.norm(w[:, :3], axis=1), None
        )
    if stream.pos:
        pos, quat, indexes = np.stack(stream.pos), np.stack(stream.quat), time_indexes(stream.pose_t)
        pose_entity = f"{ent.WORLD}/poses/{stream.plan.topic.strip('/')}"
        rec.send_columns(pose_entity, indexes=indexes, columns=rr.Transform3D.columns(translation=pos, quaternion=quat))
        send_series(rec, f"{root}/position_m", indexes, pos, [f"{a} [m]" for a in "xyz"], AXIS_COLORS)
    stream.image_t, stream.blobs, stream.media_types, stream.rgb, stream.image_bytes = [], [], [], [], 0
    stream.wrench_t, stream.wrench, stream.pose_t, stream.pos, stream.quat = [], [], [], [], []


def _finish(
    rec: Any, stream: _Stream, options: RecordingViewOptions, events: list[tuple[int, str, str]]
) -> StreamSummary:
    """Static parts, thresholds and the timing entities of one topic, once all its messages are in."""
    import rerun as rr

    plan, root = stream.plan, stream.plan.root
    log_t = np.asarray(stream.log_t, np.int64)
    dt_ms, masks, median = flag_timing(np.asarray(stream.stamp_t, np.int64), options.gap_factor)
    masks["repeated frame"] = np.asarray(stream.repeated_frame, bool)
    if len(log_t):
        send_series(
            rec, f"{root}/timing/interval_ms", time_indexes(log_t), dt_ms, ["stamp interval [ms]"], [(90, 90, 90)]
        )
        flagged = np.flatnonzero(np.logical_or.reduce(list(masks.values())))
        if len(flagged):
            rec.log(
                f"{root}/timing/flagged",
                rr.SeriesPoints(names=["gap / repeat"], colors=[(230, 40, 40)], markers=["cross"], marker_sizes=[6.0]),
                static=True,
            )
            values = np.nan_to_num(dt_ms[flagged], nan=0.0)
            rec.send_columns(
                f"{root}/timing/flagged",
                indexes=time_indexes(log_t[flagged]),
                columns=rr.Scalars.columns(scalars=values),
            )
        for what, mask in masks.items():
            for i in np.flatnonzero(mask):
                detail = f" of {dt_ms[i]:.1f} ms (median {median:.1f} ms)" if what in ("gap", "stamp goes back") else ""
                events.append((int(log_t[i]), f"{plan.topic}: {what}{detail}", "WARN"))
    if "wrench" in plan.kinds and len(log_t):
        send_thresholds(rec, f"{root}/force_norm_n", [log_t[0], log_t[-1]], options.params)
    if stream.path_points:
        path = np.stack(stream.path_points)
        path = path[:: max(1, len(path) // _MAX_PATH_POINTS)]
        name = plan.topic.strip("/")
        rec.log(
            f"{ent.WORLD}/paths/{name}", rr.LineStrips3D([path], colors=[(150, 150, 150)], radii=0.001), static=True
        )
        rec.log(f"{ent.WORLD}/poses/{name}", rr.TransformAxes3D(0.05), static=True)
    return StreamSummary(
        topic=plan.topic,
        n_messages=len(log_t),
        n_gaps=int(masks["gap"].sum()),
        n_repeated_stamps=int(masks["repeated stamp"].sum()),
        n_backwards=int(masks["stamp goes back"].sum()),
        n_repeated_frames=int(masks["repeated frame"].sum()),
        median_interval_ms=median,
    )


def log_recording(
    rec: Any,
    recording: Any,
    plan: RecordingPlan,
    options: RecordingViewOptions = RecordingViewOptions(),
    progress: bool = True,
) -> list[StreamSummary]:
    """Stream the planned topics of an open recording into `rec`; returns a timing summary per topic."""
    import rerun as rr
    from tqdm import tqdm

    rec.log(ent.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    streams = {s.topic: _Stream(s) for s in plan.streams}
    tf_streams: dict[tuple[str, str], _Stream] = {}
    bar = tqdm(total=plan.n_messages, unit="msg", desc=plan.path.name, disable=not progress, mininterval=0.5)
    with bar:
        for i, m in enumerate(recording.messages(list(streams)), start=1):
            stream = streams[m.topic]
            _add(stream, m, plan.path)
            touched = [stream, *(_add_tf(tf_streams, m, plan.path) if m.msgtype == _TF else ())]
            for s in touched:
                if s.buffered_rows >= options.block_rows or s.image_bytes >= options.block_bytes:
                    _flush(rec, s)
            if i % 1024 == 0:  # the bar per message would cost as much as the logging
                bar.update(1024)
        bar.update(bar.total - bar.n)
    events: list[tuple[int, str, str]] = [
        (recording.start_ns, f"{topic}: not shown ({why})", "INFO") for topic, why in plan.skipped
    ]
    summaries = []
    for stream in [*streams.values(), *tf_streams.values()]:
        _flush(rec, stream)
        summaries.append(_finish(rec, stream, options, events))
    if events:
        events.sort(key=lambda e: e[0])
        t_ns = np.asarray([e[0] for e in events], np.int64)
        columns = rr.TextLog.columns(text=[e[1] for e in events], level=[e[2] for e in events])
        rec.send_columns(ent.EVENTS, indexes=time_indexes(t_ns), columns=columns)
    return summaries


def _add_tf(tf_streams: dict[tuple[str, str], _Stream], m: Any, recording_path: Path) -> list[_Stream]:
    """A TFMessage carries several transforms: each child frame is a pose stream of its own."""
    touched = []
    for t in m.msg.transforms:
        key = (m.topic, str(t.child_frame_id).lstrip("/"))
        stream = tf_streams.get(key)
        if stream is None:
            stream = tf_streams[key] = _Stream(StreamPlan(f"{m.topic}/{key[1]}", _TRANSFORM, 0, ("pose",)))
        _add(stream, RawMessage(stream.plan.topic, _TRANSFORM, m.log_t_ns, t), recording_path)
        touched.append(stream)
    return touched


def log_recording_file(
    rec: Any, plan: RecordingPlan, options: RecordingViewOptions = RecordingViewOptions()
) -> list[StreamSummary]:
    """Open the planned recording, log it, print one line per topic with gaps or repeats."""
    from irdp_data.readers import open_recording

    with open_recording(plan.path) as recording:
        summaries = log_recording(rec, recording, plan, options)
    for s in summaries:
        flags = {
            "gaps": s.n_gaps,
            "repeated stamps": s.n_repeated_stamps,
            "backward stamps": s.n_backwards,
            "repeated frames": s.n_repeated_frames,
        }
        noted = ", ".join(f"{n} {what}" for what, n in flags.items() if n)
        print(
            f"  {s.topic}: {s.n_messages} messages, median interval {s.median_interval_ms:.2f} ms"
            + (f", {noted}" if noted else ""),
            flush=True,
        )
    for topic, why in plan.skipped:
        print(f"  {topic}: not shown ({why})", flush=True)
    return summaries
