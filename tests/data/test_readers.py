"""open_recording: custom types, several connections, ordering, and every kind of bad input.

Reader cost measured on this machine (2 cores, load ~1) on a 60 s, 176 MB MCAP written by
RecordingWriter (30 Hz 640x480 JPEG, 1 kHz wrench, 500 Hz pose), every message read and
deserialized (`benchmarks/readers.py` prints the table):
  rosbags (AnyReader / Reader2 + typestore.deserialize_cdr): ~9 us a message, all topics together;
  mcap.make_reader + mcap_ros2 iter_decoded_messages: ~21 us (wrench), ~24 us (pose);
  mcap.make_reader raw bytes + rosbags deserialize: ~13 us.
So intact ROS 2 MCAP files, bags and bag directories go through rosbags.
"""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter
from scipy.spatial.transform import Rotation

from irdp_data import messages as M
from irdp_data.errors import DecodeError, InputError, MissingStreamError, PartialRecordingError, UnsupportedFormatError
from irdp_data.images import decode_image, encode_image, resize_rgb
from irdp_data.readers import RecordingWarning, open_recording
from irdp_data.writers import RecordingWriter

T0 = 1_700_000_000_000_000_000

# A custom message (as in real bags: a vendor's robot state), with a nested custom type.
CUSTOM_TYPE = "my_robot/msg/ArmState"
CUSTOM_DEF = """std_msgs/Header header
float64[7] q
my_robot/Gripper gripper
string mode
================================================================================
MSG: my_robot/Gripper
float32 width
bool closed
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
"""
CUSTOM_DEF_ROS1 = CUSTOM_DEF.replace(
    "builtin_interfaces/Time stamp", "uint32 seq\ntime stamp"
)  # ROS 1 spelling of the header


def _write_custom(w: RecordingWriter, ros1: bool) -> None:
    w.register_types(CUSTOM_DEF_ROS1 if ros1 else CUSTOM_DEF, CUSTOM_TYPE)
    arm, grip = w.msg_class(CUSTOM_TYPE), w.msg_class("my_robot/msg/Gripper")
    for i in range(3):
        msg = arm(
            w.header(T0 + i, "base", i), np.arange(7, dtype=np.float64) + i, grip(np.float32(0.25 * i), i == 2), f"m{i}"
        )
        w.write_raw("/arm", CUSTOM_TYPE, T0 + i, msg)


def test_custom_types_decoded_from_embedded_definitions(tmp_path: Path, recording_kind: tuple[str, str, str]) -> None:
    fmt, storage, name = recording_kind
    path = tmp_path / name
    with RecordingWriter(path, fmt, storage) as w:
        _write_custom(w, fmt == "ros1")
    with open_recording(path) as rec:
        (topic,) = rec.topics
        assert (topic.name, topic.msgtype, topic.count) == ("/arm", CUSTOM_TYPE, 3)
        got = list(rec.messages(["/arm"]))
    assert [M.stamp_ns(m.msg) for m in got] == [T0, T0 + 1, T0 + 2]
    np.testing.assert_array_equal(got[2].msg.q, np.arange(7) + 2.0)
    assert [m.msg.gripper.width for m in got] == [0.0, 0.25, 0.5]
    assert [bool(m.msg.gripper.closed) for m in got] == [False, False, True]
    assert got[1].msg.mode == "m1"


def test_several_connections_on_one_topic_merge_in_log_time_order(
    tmp_path: Path, recording_kind: tuple[str, str, str]
) -> None:
    fmt, storage, name = recording_kind
    path = tmp_path / name
    with RecordingWriter(path, fmt, storage) as w:
        for i in range(4):  # two publishers interleaved on one topic, even and odd log times
            w.write_wrench("/ft", T0 + 2 * i, T0 + 2 * i, [1, 0, 0, 0, 0, i], frame_id="a")
            w.write_raw(
                "/ft",
                "geometry_msgs/msg/WrenchStamped",
                T0 + 2 * i + 1,
                _wrench_msg(w, T0 + 2 * i + 1, "b", i),
                publisher="/other_node",
            )
    with open_recording(path) as rec:
        (topic,) = rec.topics
        assert (topic.count, topic.connections) == (8, 2)
        got = list(rec.messages(["/ft"]))
    assert [m.log_t_ns for m in got] == [T0 + k for k in range(8)]
    assert [M.frame_id(m.msg) for m in got] == ["a", "b"] * 4


def _wrench_msg(w: RecordingWriter, stamp_ns: int, frame: str, i: int) -> object:
    v3, wr = w.msg_class("geometry_msgs/msg/Vector3"), w.msg_class("geometry_msgs/msg/Wrench")
    return w.msg_class("geometry_msgs/msg/WrenchStamped")(
        w.header(stamp_ns, frame), wr(v3(2.0, 0, 0), v3(0, 0, float(i)))
    )


def test_out_of_order_log_times_come_back_sorted(tmp_path: Path, recording_kind: tuple[str, str, str]) -> None:
    fmt, storage, name = recording_kind
    path = tmp_path / name
    with RecordingWriter(path, fmt, storage) as w:
        for log in (5, 1, 4, 2, 3):
            w.write_wrench("/ft", T0 + log, T0 + log, [log, 0, 0, 0, 0, 0])
    with open_recording(path) as rec:
        assert [m.log_t_ns - T0 for m in rec.messages(["/ft"])] == [1, 2, 3, 4, 5]


def test_repeated_header_stamps_are_kept(tmp_path: Path) -> None:
    path = tmp_path / "a.bag"
    with RecordingWriter(path, "ros1") as w:
        for i in range(6):
            w.write_transform("/ee", T0 + (i // 2) * 1000, T0 + i, [i, 0, 0], [0, 0, 0, 1], "base", "ee")
    with open_recording(path) as rec:
        assert [M.stamp_ns(m.msg) - T0 for m in rec.messages(["/ee"])] == [0, 0, 1000, 1000, 2000, 2000]


# ------------------------------------------------------------------------------------ bad inputs
def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file or directory"):
        open_recording(tmp_path / "nope.mcap")


def test_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    path.touch()
    with pytest.raises(UnsupportedFormatError) as err:
        open_recording(path)
    assert str(err.value) == f"{path}: empty file"


def test_not_a_recording(tmp_path: Path) -> None:
    path = tmp_path / "notes.mcap"
    path.write_text("just some text, not a recording\n" * 10)
    with pytest.raises(UnsupportedFormatError, match=r"notes.mcap: not an MCAP file, ROS 2 bag or ROS 1 bag"):
        open_recording(path)


def test_directory_without_metadata(tmp_path: Path) -> None:
    (tmp_path / "bagdir").mkdir()
    with pytest.raises(UnsupportedFormatError, match="without metadata.yaml"):
        open_recording(tmp_path / "bagdir")


def test_cut_ros1_bag_refused_in_one_line(tmp_path: Path) -> None:
    path = tmp_path / "a.bag"
    with RecordingWriter(path, "ros1") as w:
        for i in range(2000):
            w.write_wrench("/ft", T0 + i, T0 + i, [i, 0, 0, 0, 0, 0])
    cut = tmp_path / "cut.bag"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(PartialRecordingError) as err:  # the chunks hold messages: salvage can read them
        open_recording(cut)
    assert "cut.bag" in str(err.value) and "\n" not in str(err.value) and "--salvage" in str(err.value)


def _long_mcap(path: Path, n: int = 3000) -> None:
    """Several 1 MiB chunks (incompressible 'images' every 10 ms), so a cut lands inside one."""
    noise = np.random.default_rng(0).integers(0, 256, 8192 * 40, dtype=np.uint8).tobytes()
    with RecordingWriter(path) as w:
        for i in range(n):
            w.write_wrench("/ft", T0 + i * 1_000_000, T0 + i * 1_000_000, [i, 0, 0, 0, 0, 0])
            if i % 10 == 0:
                k = (i // 10) % 40
                w.write_compressed_image(
                    "/cam", T0 + i * 1_000_000, T0 + i * 1_000_000, noise[k * 8192 : (k + 1) * 8192]
                )


def test_truncated_mcap_is_refused_or_salvaged_with_a_warning(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    _long_mcap(full)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.6)])
    with pytest.raises(PartialRecordingError, match=r"truncated MCAP.*the last at log time 1700000001\.\d+s") as err:
        open_recording(cut)
    assert "cut.mcap" in str(err.value) and "--salvage" in str(err.value) and "\n" not in str(err.value)
    with pytest.warns(RecordingWarning, match="truncated MCAP"):
        rec = open_recording(cut, salvage=True)
    with rec:
        assert len(rec.warnings) == 1 and "cut.mcap" in rec.warnings[0] and "salvaged" in rec.warnings[0]
        assert len(rec.losses) == 1 and "truncated MCAP" in rec.losses[0]
        ft = next(t for t in rec.topics if t.name == "/ft")
        got = [M.wrench6(m.msg)[0] for m in rec.messages(["/ft"])]
    # a prefix of the original, complete records only, and the count agrees with the listing
    assert 0 < len(got) < 3000 and got == [float(i) for i in range(len(got))]
    assert ft.count == len(got)


def test_truncated_ros2_mcap_bag_directory_is_salvaged(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    with RecordingWriter(bag, "ros2", "mcap") as w:
        for i in range(3000):
            w.write_wrench("/ft", T0 + i, T0 + i, [i, 0, 0, 0, 0, 0])
            if i % 10 == 0:
                w.write_compressed_image("/cam", T0 + i, T0 + i, np.random.default_rng(i).bytes(8192))
    (inner,) = bag.glob("*.mcap")
    inner.write_bytes(inner.read_bytes()[: inner.stat().st_size // 2])
    with pytest.raises(PartialRecordingError, match="truncated MCAP"):
        open_recording(bag)
    with pytest.warns(RecordingWarning, match="truncated MCAP"):
        rec = open_recording(bag, salvage=True)
    with rec:
        assert rec.format == "ros2-mcap"
        got = [M.wrench6(m.msg)[0] for m in rec.messages(["/ft"])]
    assert 0 < len(got) < 3000 and got == [float(i) for i in range(len(got))]


def test_mcap_cut_inside_the_header_is_refused(tmp_path: Path) -> None:
    full = tmp_path / "full.mcap"
    _long_mcap(full, 10)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[:12])
    with pytest.raises(UnsupportedFormatError, match="cut.mcap: not a readable MCAP file"):
        open_recording(cut)


def test_json_encoded_mcap_is_listed_but_not_decoded(tmp_path: Path) -> None:
    path = tmp_path / "json.mcap"
    with open(path, "wb") as f:
        w = McapWriter(f)
        w.start(profile="", library="test")
        schema = w.register_schema("Pose", "jsonschema", json.dumps({"type": "object"}).encode())
        ch = w.register_channel("/pose", "json", schema)
        for i in range(3):
            w.add_message(ch, log_time=T0 + i, publish_time=T0 + i, data=json.dumps({"x": i}).encode())
        w.finish()
    with open_recording(path) as rec:
        (topic,) = rec.topics
        assert (topic.name, topic.msgtype, topic.count, topic.encoding, topic.decodable) == (
            "/pose",
            "Pose",
            3,
            "json",
            False,
        )
        with pytest.raises(UnsupportedFormatError) as err:
            list(rec.messages(["/pose"]))
    assert str(err.value) == f"{path}, topic /pose: unsupported message encoding json on topic /pose"


def test_corrupt_payload_names_topic_and_time(tmp_path: Path, recording_kind: tuple[str, str, str]) -> None:
    fmt, storage, name = recording_kind
    path = tmp_path / name
    with RecordingWriter(path, fmt, storage) as w:
        w.write_wrench("/ft", T0, T0, [1, 2, 3, 4, 5, 6])
        w.write_serialized("/ft", "geometry_msgs/msg/WrenchStamped", T0 + 1_500_000_000, b"\x00\x01\x00\x00\x07")
    with open_recording(path) as rec:
        it = rec.messages(["/ft"])
        assert M.wrench6(next(it).msg).tolist() == [1, 2, 3, 4, 5, 6]
        with pytest.raises(DecodeError) as err:
            next(it)
    text = str(err.value)
    assert text.startswith(f"{path}, topic /ft, t=1700000001.500000s: cannot decode geometry_msgs/msg/WrenchStamped")
    assert "\n" not in text


def test_unknown_topic(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    with RecordingWriter(path) as w:
        w.write_wrench("/ft", T0, T0, [0] * 6)
    with (
        open_recording(path) as rec,
        pytest.raises(MissingStreamError, match=r"topic /wrench: no such topic .*\(topics: /ft\)"),
    ):
        list(rec.messages(["/wrench"]))


def test_same_type_defined_twice_differently(tmp_path: Path) -> None:
    """Two connections embedding different definitions of one type each decode with their own."""
    path = tmp_path / "a.bag"
    with RecordingWriter(path, "ros1") as w:
        w.register_types("float64 value\n", "my_pkg/msg/Reading")
        w.write_raw("/a", "my_pkg/msg/Reading", T0, w.msg_class("my_pkg/msg/Reading")(1.5))
    other = tmp_path / "b.bag"
    with RecordingWriter(other, "ros1") as w:
        w.register_types("int32 value\nstring unit\n", "my_pkg/msg/Reading")
        w.write_raw("/b", "my_pkg/msg/Reading", T0 + 1, w.msg_class("my_pkg/msg/Reading")(7, "N"))
    # Merge both into one bag: copy the connections with their own definitions.
    from rosbags.rosbag1 import Reader, Writer

    merged = tmp_path / "merged.bag"
    with Writer(merged) as out:
        for src in (path, other):
            with Reader(src) as r:
                for c in r.connections:
                    conn = out.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
                    for _, t, raw in r.messages([c]):
                        out.write(conn, t, raw)
    with open_recording(merged) as rec:
        got = {m.topic: m.msg for m in rec.messages(["/a", "/b"])}
    assert got["/a"].value == 1.5
    assert (got["/b"].value, got["/b"].unit) == (7, "N")


# ------------------------------------------------------------------------ images and messages
def _compressed(data: bytes, fmt: str = "jpeg") -> SimpleNamespace:
    return SimpleNamespace(header=_hdr(T0 + 250_000_000), format=fmt, data=np.frombuffer(data, np.uint8))


def _hdr(stamp_ns: int, frame: str = "cam") -> SimpleNamespace:
    return SimpleNamespace(stamp=SimpleNamespace(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame)


def test_jpeg_decodes_to_rgb_in_the_right_channel_order() -> None:
    rgb = np.zeros((16, 16, 3), np.uint8)
    rgb[..., 0] = 200  # pure red: a BGR/RGB mix-up would make it blue
    got = decode_image(_compressed(encode_image(rgb, "jpeg", quality=95)))
    assert got.shape == (16, 16, 3) and got.dtype == np.uint8
    assert np.abs(got.astype(int) - rgb).max() <= 3


def test_undecodable_image_names_file_topic_and_stamp() -> None:
    with pytest.raises(DecodeError) as err:
        decode_image(_compressed(b"\xff\xd8 not really a jpeg"), file="run.bag", topic="/cam")
    assert str(err.value) == (
        "run.bag, topic /cam, t=1700000000.250000s: undecodable jpeg image (20 bytes): its header does not parse"
    )


def test_raw_image_with_row_padding_and_unsupported_encodings() -> None:
    rgb = (np.arange(2 * 3 * 3) * 10).astype(np.uint8).reshape(2, 3, 3)
    padded = np.zeros((2, 12), np.uint8)  # step 12 > 9: rows padded as some drivers do
    padded[:, :9] = rgb.reshape(2, 9)
    msg = SimpleNamespace(header=_hdr(T0), height=2, width=3, encoding="rgb8", step=12, data=padded.reshape(-1))
    np.testing.assert_array_equal(decode_image(msg), rgb)
    with pytest.raises(DecodeError, match="unsupported Image encoding '16UC1'"):
        decode_image(
            SimpleNamespace(header=_hdr(T0), height=2, width=3, encoding="16UC1", step=6, data=np.zeros(12, np.uint8))
        )
    with pytest.raises(DecodeError, match="does not fit its 9 data bytes"):
        decode_image(
            SimpleNamespace(header=_hdr(T0), height=2, width=3, encoding="rgb8", step=9, data=np.zeros(9, np.uint8))
        )


def test_resize_rgb_area_average() -> None:
    img = np.zeros((4, 4, 3), np.uint8)
    img[:2, :2] = 100  # the top-left 2x2 block averages into the top-left output pixel
    out = resize_rgb(img, (2, 2))
    assert out.shape == (2, 2, 3)
    assert out[0, 0].tolist() == [100, 100, 100] and out[1, 1].tolist() == [0, 0, 0]
    assert resize_rgb(img, (4, 4)) is img
    with pytest.raises(ValueError, match="expected positive"):
        resize_rgb(img, (0, 2))


def test_stream_kinds_and_wrench_frames() -> None:
    assert M.stream_kinds("sensor_msgs/msg/CompressedImage") == ("camera",)
    assert M.stream_kinds("geometry_msgs/msg/WrenchStamped") == ("wrench",)
    assert M.stream_kinds("tf2_msgs/msg/TFMessage") == ("pose",)
    assert M.stream_kinds("franka_msgs/msg/FrankaState") == ("wrench", "pose")
    assert M.stream_kinds("sensor_msgs/msg/JointState") == ()
    assert not M.wrench_frame_is_base("franka_msgs/msg/FrankaState")  # read from K_F_ext_hat_K, at the TCP
    assert not M.wrench_frame_is_base("geometry_msgs/msg/WrenchStamped")


def test_franka_state_pose_is_column_major() -> None:
    rot = Rotation.from_euler("xyz", [0.3, -0.2, 1.1])
    m = np.eye(4)
    m[:3, :3] = rot.as_matrix()
    m[:3, 3] = [0.4, -0.1, 0.6]
    state = SimpleNamespace(
        O_T_EE=m.T.reshape(-1), K_F_ext_hat_K=np.arange(6.0), O_F_ext_hat_K=-np.arange(6.0)
    )  # column-major storage
    pos, quat = M.pose7(state)
    np.testing.assert_allclose(pos, [0.4, -0.1, 0.6])
    np.testing.assert_allclose(Rotation.from_quat(quat).as_matrix(), rot.as_matrix(), atol=1e-12)
    np.testing.assert_array_equal(M.wrench6(state), np.arange(6.0))


def test_tf_lookup_ignores_leading_slash_and_checks_parent() -> None:
    def tfs(parent: str, child: str) -> SimpleNamespace:
        return SimpleNamespace(header=_hdr(T0, parent), child_frame_id=child)

    msg = SimpleNamespace(transforms=[tfs("/world", "/base"), tfs("base", "tool0")])
    assert M.tf_lookup(msg, "base") is msg.transforms[0]
    assert M.tf_lookup(msg, "tool0", "base") is msg.transforms[1]
    assert M.tf_lookup(msg, "tool0", "world") is None
    assert M.tf_lookup(msg, "camera") is None
