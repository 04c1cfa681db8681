"""Synthetic recordings with analytic ground truth, written with `irdp_data.writers.RecordingWriter`.

The TCP follows a known smooth trajectory; a known world wrench acts on it and the wrist sensor
reports it rotated into the TCP frame (`frames.wrench_world_to_tcp`). Camera frame k is a flat
colour that encodes k, so a test can tell which frame the ingest picked. Faults (NaN wrench,
stamps that repeat / arrive out of order / go back / jump, an undecodable frame, a missing
stream, extra topics) are switched on by arguments.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from irdp_data.frames import wrench_world_to_tcp
from irdp_data.images import encode_image
from irdp_data.writers import RecordingWriter

__all__ = ["Truth", "write_recording", "frame_index", "T0_NS"]

T0_NS = 1_700_000_000_000_000_000  # epoch ns of the recording's first header stamp
SEC = 1_000_000_000


@dataclass
class Truth:
    """The analytic signals behind a recording (time in seconds since T0_NS)."""

    camera_stamps_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    @staticmethod
    def pos(t_s: np.ndarray) -> np.ndarray:
        t = np.asarray(t_s, dtype=np.float64)
        return np.stack([0.4 + 0.05 * np.sin(2 * np.pi * 0.3 * t), 0.1 * t, 0.2 - 0.02 * t], axis=-1)

    @staticmethod
    def rot(t_s: np.ndarray) -> Rotation:
        t = np.asarray(t_s, dtype=np.float64)
        # Tool pointing down (180 deg about x), then a slow turn about the world z axis.
        return Rotation.from_rotvec(np.stack([0 * t, 0 * t, 0.4 * t], axis=-1)) * Rotation.from_euler("x", np.pi)

    @classmethod
    def quat(cls, t_s: np.ndarray) -> np.ndarray:
        return cls.rot(t_s).as_quat()

    @staticmethod
    def wrench_world(t_s: np.ndarray) -> np.ndarray:
        """Force on the TCP in the world frame: a table pushing up with 1..5 N, a sideways drag."""
        t = np.asarray(t_s, dtype=np.float64)
        return np.stack(
            [0.8 * np.sin(t), -0.5 + 0 * t, 3.0 + 2.0 * np.sin(2.0 * t), 0.1 + 0 * t, 0.2 * np.cos(t), -0.05 + 0 * t],
            axis=-1,
        )

    @classmethod
    def wrench_tcp(cls, t_s: np.ndarray) -> np.ndarray:
        return wrench_world_to_tcp(cls.wrench_world(t_s), cls.quat(t_s))


def frame_colour(k: int) -> tuple[int, int, int]:
    return (16 + (k % 28) * 8, 16 + (k // 28 % 28) * 8, 128)


def frame_index(rgb: np.ndarray) -> int:
    """The k a flat frame of `frame_colour(k)` encodes (robust to JPEG and resizing)."""
    r, g = (float(np.mean(rgb[..., c])) for c in (0, 1))
    return int(round((r - 16) / 8)) + 28 * int(round((g - 16) / 8))


StampFault = Literal["repeat", "shuffle", "backwards", "jump", "outlier"]
CameraKind = Literal["jpeg", "png", "rgb8", "bgr8", "mono8"]


def write_recording(
    path: str | Path,
    fmt: Literal["mcap", "ros2", "ros1"] = "mcap",
    ros2_storage: Literal["mcap", "sqlite3"] = "mcap",
    *,
    duration_s: float = 3.0,
    camera_hz: float = 30.0,
    wrench_hz: float = 500.0,
    pose_hz: float = 100.0,
    image_wh: tuple[int, int] = (32, 24),
    camera: CameraKind | None = "jpeg",
    camera_start_s: float = 0.0,
    pose_start_s: float = 0.05,
    pose_as: Literal["pose", "transform", "tf"] = "pose",
    cmd_pose_topic: bool = False,
    extra_wrench_topic: bool = False,
    wrench_fault: StampFault | None = None,
    nan_wrench_at_s: float | None = None,
    bad_image_at_s: float | None = None,
    latency_s: dict[str, float] | None = None,
    wrench_in_world: bool = False,
    stamp_jitter_s: float = 0.0,
) -> Truth:
    """Write a recording; returns the ground truth (camera stamps included).

    Header stamps are the true sample instants; log times are later by a per-stream latency,
    so log order and stamp order differ across streams as in real recorders. `stamp_jitter_s`
    moves every header stamp by a seeded uniform offset in [-jitter, +jitter] (a clock that
    samples unevenly; keep it under half the fastest period so each stream stays in order).
    """
    truth = Truth()
    lat = {"camera": 0.015, "wrench": 0.001, "pose": 0.002, **(latency_s or {})}
    streams = {
        "wrench": (wrench_hz, 0.0, ["wrench:extra"] if extra_wrench_topic else []),
        "pose": (pose_hz, pose_start_s, ["pose:cmd"] if cmd_pose_topic else []),
    }
    if camera is not None:
        streams = {"camera": (camera_hz, camera_start_s, []), **streams}
    events, stamps_of = _events(streams, duration_s, lat, stamp_jitter_s)
    truth.camera_stamps_ns = stamps_of.get("camera", truth.camera_stamps_ns)
    events.sort()
    events = _apply_wrench_fault(events, wrench_fault)

    t_s, wrench, pose = _values(events, Truth.wrench_world if wrench_in_world else Truth.wrench_tcp)
    with RecordingWriter(path, fmt, ros2_storage) as w:
        for i, (log_t, _, kind, (stamp, payload)) in enumerate(events):
            if kind == "camera":
                _write_frame(w, camera, int(payload), stamp, log_t, image_wh, bad_image_at_s)  # type: ignore[arg-type]
            elif kind.startswith("wrench"):
                wr = wrench[i].copy()
                if nan_wrench_at_s is not None and abs(t_s[i] - nan_wrench_at_s) < 0.5 / wrench_hz:
                    wr[2] = np.nan
                topic = "/ft_sensor/wrench" if kind == "wrench" else "/ft_sensor/raw"
                w.write_wrench(topic, stamp, log_t, wr, frame_id="tcp")
            else:
                _write_pose(w, kind, pose_as, stamp, log_t, *(v[i] for v in pose))
    return truth


def _values(events: list, wrench_of) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """Each event's true sample time (s), wrench and (position, quaternion, flange position), all
    computed in one call per signal: scipy rotations one message at a time cost most of the writing."""
    t_s = np.array([((p[1] if isinstance(p, tuple) else s) - T0_NS) / SEC for *_, (s, p) in events])
    # (a wrench with a corrupt stamp carries ("value_at", the true stamp))
    flange = Truth.pos(t_s) - Truth.rot(t_s).apply([0.0, 0.0, 0.05])
    return t_s, wrench_of(t_s), (Truth.pos(t_s), Truth.quat(t_s), flange)


def _events(
    streams: dict[str, tuple[float, float, list[str]]], duration_s: float, lat: dict[str, float], jitter_s: float
) -> tuple[list[tuple[int, int, str, object]], dict[str, np.ndarray]]:
    """(log_t_ns, order, kind, (stamp_ns, payload)) of every message, and each stream's stamps.

    A stream is (rate_hz, start_s, kinds that share its stamps); a camera message's payload is
    its frame index."""
    events: list[tuple[int, int, str, object]] = []
    jitter_rng = np.random.default_rng(7)
    stamps_of = {}
    for kind, (rate_hz, start_s, also) in streams.items():
        n = int(np.floor((duration_s - start_s) * rate_hz + 1e-9)) + 1
        jitter = jitter_rng.uniform(-jitter_s, jitter_s, n) if jitter_s else np.zeros(n)
        stamps_of[kind] = T0_NS + np.round((start_s + np.arange(n) / rate_hz + jitter) * SEC).astype(np.int64)
        for k, t in enumerate(stamps_of[kind]):
            for each in (kind, *also):
                payload = k if kind == "camera" else None
                events.append((int(t) + round(lat[kind] * SEC), len(events), each, (int(t), payload)))
    return events, stamps_of


def _write_pose(
    w: RecordingWriter,
    kind: str,
    pose_as: str,
    stamp: int,
    log_t: int,
    pos: np.ndarray,
    quat: np.ndarray,
    flange: np.ndarray,
) -> None:
    if kind == "pose:cmd":  # a commanded pose that leads the measured one: must not be chosen
        w.write_pose("/tcp_pose_cmd", stamp, log_t, pos + 0.01, quat)
    elif pose_as == "pose":
        w.write_pose("/tcp_pose", stamp, log_t, pos, quat)
    elif pose_as == "transform":
        w.write_transform("/tcp_transform", stamp, log_t, pos, quat, "base", "tool0")
    else:  # base -> flange (the pose 5 cm above the TCP) -> tool0 (5 cm along flange z), plus a camera
        tf = [(flange, quat, "base", "flange"), ((1.0, 2.0, 3.0), (0, 0, 0, 1), "base", "camera")]
        w.write_tf(stamp, log_t, tf)
        w.write_tf(stamp, log_t, [((0.0, 0.0, 0.05), (0, 0, 0, 1), "flange", "tool0")], topic="/tf_static")


def _write_frame(
    w: RecordingWriter,
    camera: CameraKind,
    k: int,
    stamp: int,
    log_t: int,
    image_wh: tuple[int, int],
    bad_image_at_s: float | None,
) -> None:
    width, height = image_wh
    rgb = np.empty((height, width, 3), np.uint8)
    rgb[...] = frame_colour(k)
    if bad_image_at_s is not None and abs((stamp - T0_NS) / SEC - bad_image_at_s) < 1e-3 + 0.5 / 30:
        w.write_compressed_image("/camera/image/compressed", stamp, log_t, b"\xff\xd8 not really a jpeg", "jpeg")
    elif camera in ("jpeg", "png"):
        w.write_compressed_image("/camera/image/compressed", stamp, log_t, encode_image(rgb, camera, 95), camera)
    elif camera == "mono8":
        grey = np.full((height, width), frame_colour(k)[0], np.uint8)
        w.write_image("/camera/image/compressed", stamp, log_t, grey, "mono8")
    else:
        w.write_image("/camera/image/compressed", stamp, log_t, rgb, camera)


def _apply_wrench_fault(events: list, fault: StampFault | None) -> list:
    if fault is None:
        return events
    wrench = [i for i, e in enumerate(events) if e[2] == "wrench"]
    mid = wrench[len(wrench) // 2]
    out = list(events)
    if fault == "repeat":  # every 10th wrench message is sent twice
        for i in reversed(wrench[::10]):
            out.insert(i + 1, out[i])
    elif fault == "shuffle":  # stamps of pairs swapped (log times kept): one arrives a sample late
        for a, b in zip(wrench[1::20], wrench[2::20]):
            (la, oa, ka, pa), (lb, ob, kb, pb) = out[a], out[b]
            out[a], out[b] = (la, oa, ka, pb), (lb, ob, kb, pa)
    elif fault == "backwards":  # one stamp 1 s in the past
        log_t, order, kind, (stamp, payload) = out[mid]
        out[mid] = (log_t, order, kind, (stamp - SEC, payload))
    elif fault == "outlier":  # one stamp 2 s in the future (its log time and value kept)
        log_t, order, kind, (stamp, payload) = out[mid]
        out[mid] = (log_t, order, kind, (stamp + 2 * SEC, ("value_at", stamp)))
    elif fault == "jump":  # the wrench clock jumps 2 s ahead half-way
        out = [
            (lt, o, k, (s + 2 * SEC, p)) if k == "wrench" and i >= mid else (lt, o, k, (s, p))
            for i, (lt, o, k, (s, p)) in enumerate(out)
        ]
    return out
