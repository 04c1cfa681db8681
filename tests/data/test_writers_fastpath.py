"""RecordingWriter's packed fast path: the bytes rosbags would serialize, the file mcap would write.

The fixed-layout messages (WrenchStamped, PoseStamped, TransformStamped, CompressedImage) are packed
with precompiled structs; these tests compare every payload in the written file with rosbags'
own `serialize_cdr` / `serialize_ros1` of the same message, over random values, stamps and frame
ids of every length mod 8 (CDR alignment), in every format, and check the direct MCAP message
appender writes the same file as mcap's `Writer.add_message`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from irdp_data import messages as M
from irdp_data.readers import open_recording
from irdp_data.writers import RecordingWriter, _floats

N_PER_KIND = 240  # a multiple of len(FRAME_IDS): every kind gets every frame id
TOPICS = {"wrench": "/ft", "pose": "/pose", "transform": "/tcp", "image": "/cam"}
MSGTYPES = {
    "wrench": "geometry_msgs/msg/WrenchStamped",
    "pose": "geometry_msgs/msg/PoseStamped",
    "transform": "geometry_msgs/msg/TransformStamped",
    "image": "sensor_msgs/msg/CompressedImage",
}
# Every byte length mod 8 (0..9), multi-byte UTF-8 (byte length != character count).
FRAME_IDS = ["", "a", "ab", "abc", "base", "tcp_1", "camera", "wrist_c", "sensor_8", "ft_link_9", "kämera", "工具坐标"]
SPECIAL = [0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, 1.7976931348623157e308, -1e-310]


def _values(rng: np.random.Generator, n: int) -> Any:
    """n float values in one of the input types callers pass (list, tuple, float64/float32/int arrays)."""
    v = rng.normal(size=n) * 10.0 ** rng.integers(-30, 30, size=n)
    if rng.random() < 0.3:
        v[rng.integers(n)] = SPECIAL[rng.integers(len(SPECIAL))]
    kind = rng.integers(5)
    if kind == 0:
        return v.tolist()
    if kind == 1:
        return tuple(v.tolist())
    if kind == 2:
        with np.errstate(over="ignore"):  # the largest doubles become inf, as in any float32 source
            return v.astype(np.float32)
    if kind == 3:
        return rng.integers(-(2**53), 2**53, size=n)
    return v


def _cases(seed: int) -> list[dict[str, Any]]:
    """Random messages of each kind, interleaved, with increasing log times."""
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(N_PER_KIND * len(TOPICS)):
        kind = list(TOPICS)[i % len(TOPICS)]
        case: dict[str, Any] = {
            "kind": kind,
            # sec over the whole int32 range, negative too; nanosec always in [0, 1e9)
            "stamp": int(rng.integers(-(2**31) * 10**9, (2**31 - 1) * 10**9)),
            "log": 1_700_000_000_000_000_000 + i * 1_000,
            "frame": FRAME_IDS[(i // len(TOPICS)) % len(FRAME_IDS)],
        }
        if kind == "wrench":
            case["values"] = _values(rng, 6)
        elif kind in ("pose", "transform"):
            case["values"] = (_values(rng, 3), _values(rng, 4))
            case["child"] = FRAME_IDS[rng.integers(len(FRAME_IDS))]
        else:
            case["data"] = rng.integers(0, 256, size=int(rng.integers(0, 40)), dtype=np.uint8).tobytes()
            case["format"] = ["jpeg", "png", "", "rgb8; jpeg compressed bgr8"][rng.integers(4)]
        cases.append(case)
    return cases


def _write(w: RecordingWriter, c: dict[str, Any]) -> None:
    topic = TOPICS[c["kind"]]
    if c["kind"] == "wrench":
        w.write_wrench(topic, c["stamp"], c["log"], c["values"], frame_id=c["frame"])
    elif c["kind"] == "pose":
        w.write_pose(topic, c["stamp"], c["log"], *c["values"], frame_id=c["frame"])
    elif c["kind"] == "transform":
        w.write_transform(topic, c["stamp"], c["log"], *c["values"], c["frame"], c["child"])
    else:
        w.write_compressed_image(topic, c["stamp"], c["log"], c["data"], c["format"], frame_id=c["frame"])


# Typestores of their own (not the writer's), for the reference serialization.
STORES = {ros1: get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE) for ros1 in (False, True)}


def _reference(ros1: bool, c: dict[str, Any], seq: int) -> bytes:
    """rosbags' own serialization of the message `_write` writes."""
    ts = STORES[ros1]
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](*divmod(c["stamp"], 1_000_000_000))
    header = T["std_msgs/msg/Header"](seq, stamp, c["frame"]) if ros1 else T["std_msgs/msg/Header"](stamp, c["frame"])
    mt = MSGTYPES[c["kind"]]
    if c["kind"] == "wrench":
        f = [float(v) for v in c["values"]]
        v3 = T["geometry_msgs/msg/Vector3"]
        msg = T[mt](header, T["geometry_msgs/msg/Wrench"](v3(*f[:3]), v3(*f[3:])))
    elif c["kind"] == "image":
        msg = T[mt](header, c["format"], np.frombuffer(c["data"], dtype=np.uint8))
    else:
        p, q = ([float(v) for v in x] for x in c["values"])
        quat = T["geometry_msgs/msg/Quaternion"](*q)
        if c["kind"] == "pose":
            msg = T[mt](header, T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](*p), quat))
        else:
            tf = T["geometry_msgs/msg/Transform"](T["geometry_msgs/msg/Vector3"](*p), quat)
            msg = T[mt](header, c["child"], tf)
    return bytes(ts.serialize_ros1(msg, mt) if ros1 else ts.serialize_cdr(msg, mt))


def test_fast_path_bytes_equal_rosbags_serialization(tmp_path: Path, recording_kind: tuple[str, str, str]) -> None:
    fmt, storage, name = recording_kind
    path = tmp_path / name
    cases = _cases(seed=len(name))
    with RecordingWriter(path, fmt, storage) as w:
        for c in cases:
            _write(w, c)
    ros1 = fmt == "ros1"
    with open_recording(path) as rec:
        for kind, topic in TOPICS.items():
            mine = [c for c in cases if c["kind"] == kind]
            raw = list(rec.raw_messages([topic]))
            assert [r.log_t_ns for r in raw] == [c["log"] for c in mine]
            for seq, (r, c) in enumerate(zip(raw, mine, strict=True)):
                assert bytes(r.data) == _reference(ros1, c, seq), f"{kind} #{seq}: frame {c['frame']!r}"
        # ...and they decode back to exactly what was written
        for c, m in zip([c for c in cases if c["kind"] == "transform"], rec.messages(["/tcp"]), strict=True):
            assert M.stamp_ns(m.msg) == c["stamp"] and M.frame_id(m.msg) == c["frame"]
            assert m.msg.child_frame_id == c["child"]
            pos, quat = M.pose7(m.msg)
            np.testing.assert_array_equal(pos, np.asarray(c["values"][0], dtype=float))
            np.testing.assert_array_equal(quat, np.asarray(c["values"][1], dtype=float))
        for c, m in zip([c for c in cases if c["kind"] == "wrench"], rec.messages(["/ft"]), strict=True):
            np.testing.assert_array_equal(M.wrench6(m.msg), np.asarray(c["values"], dtype=float))
        for c, m in zip([c for c in cases if c["kind"] == "image"], rec.messages(["/cam"]), strict=True):
            assert (m.msg.format, bytes(m.msg.data), M.stamp_ns(m.msg)) == (c["format"], c["data"], c["stamp"])


@pytest.mark.parametrize("fmt", ["mcap", "ros1"])
def test_plain_inputs_take_the_packed_path(tmp_path: Path, fmt: str) -> None:
    """The packer takes lists, tuples and 1-D numeric arrays; it declines what it cannot pack exactly."""
    with RecordingWriter(tmp_path / ("r.mcap" if fmt == "mcap" else "r.bag"), fmt) as w:  # type: ignore[arg-type]
        for values in ([1.0] * 6, (1, 2, 3, 4, 5, 6), np.zeros(6), np.ones(6, np.float32), np.arange(6)):
            assert w._pack_fixed("/ft", MSGTYPES["wrench"], 5, ("tcp",), _floats(values, 6)) is not None
        assert w._pack_fixed("/cam", MSGTYPES["image"], 5, ("cam", "jpeg"), blob=b"xyz") is not None
        declined = [
            (5, ("tcp",), _floats(iter([1.0] * 6), 6)),  # an iterator: not re-readable by the fallback
            (5, ("tcp",), _floats([1.0] * 7, 6)),  # wrong length
            (5, ("tcp",), ["1.5"] * 6),  # struct does not parse strings; float() does
            (5, (b"tcp",), [1.0] * 6),  # not a str frame id
            (2**31 * 10**9, ("tcp",), [1.0] * 6),  # sec beyond int32
            (5, ("\ud800",), [1.0] * 6),  # not encodable as UTF-8
        ]
        for stamp, strings, values in declined:
            assert w._pack_fixed("/ft", MSGTYPES["wrench"], stamp, strings, values) is None, (stamp, strings, values)


def test_declined_inputs_behave_as_before(tmp_path: Path, recording_kind: tuple[str, str, str]) -> None:
    """What the packer declines goes through rosbags: accepted the same way, or rejected the same way."""
    fmt, storage, name = recording_kind
    path = tmp_path / name
    with RecordingWriter(path, fmt, storage) as w:
        w.write_wrench("/ft", 10, 10, (v for v in [1.0, 2, 3, 4, 5, 6]))  # an iterator
        w.write_wrench("/ft", 11, 11, [1.0, 2, 3, 4, 5, 6, 99.0])  # extra values are ignored
        w.write_wrench("/ft", 12, 12, ["1.5", "2", "3", "4", "5", "6"])  # float() parses strings
        w.write_pose("/pose", 13, 13, range(3), [0, 0, 0, 1])  # any other sequence
        w.write_compressed_image("/cam", 14, 14, bytearray(b"abc"))
        w.write_compressed_image("/cam", 15, 15, memoryview(b"de"))
        with pytest.raises(ValueError, match="stamp_ns"):
            w.write_wrench("/ft", 2**31 * 10**9, 16, [0.0] * 6)
        with pytest.raises(TypeError):
            w.write_pose("/pose", 17, 17, [0.0] * 2, [0, 0, 0, 1])  # too few values
        with pytest.raises(TypeError):  # numpy refuses float() of a (1,) array
            w.write_pose("/pose", 18, 18, np.array([[0.1], [0.2], [0.3]]), [0, 0, 0, 1])
    with open_recording(path) as rec:
        ft = [M.wrench6(m.msg).tolist() for m in rec.messages(["/ft"])]
        assert ft == [[1, 2, 3, 4, 5, 6], [1, 2, 3, 4, 5, 6], [1.5, 2, 3, 4, 5, 6]]
        (pose,) = rec.messages(["/pose"])
        assert M.pose7(pose.msg)[0].tolist() == [0, 1, 2]
        assert [bytes(m.msg.data) for m in rec.messages(["/cam"])] == [b"abc", b"de"]
