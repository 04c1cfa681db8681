"""RecordingWriter: every format round-trips exact values through the libraries' own readers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from irdp_data import messages as M
from irdp_data.images import decode_image, encode_image
from irdp_data.readers import open_recording
from irdp_data.writers import RecordingWriter, sidecar_path

T0 = 1_700_000_000_123_456_789  # ns; not a round number, so sec/nanosec splitting is exercised


def _write_known(w: RecordingWriter) -> None:
    """10 wrench, 5 pose, 5 transform, 2 tf, 4 camera messages with values derived from the index."""
    for i in range(10):
        w.write_wrench(
            "/ft",
            T0 + i * 1_000_000,
            T0 + i * 1_000_000 + 300,
            [i, -i, 0.5 * i, 1e-3 * i, 2.0, -3.5],
            frame_id="sensor",
        )
    for i in range(5):
        w.write_pose(
            "/pose",
            T0 + i * 2_000_000,
            T0 + i * 2_000_000 + 400,
            [0.1 * i, 0.2, -0.3],
            [0.0, 0.0, np.sin(0.1 * i), np.cos(0.1 * i)],
        )
        w.write_transform(
            "/tcp",
            T0 + i * 2_000_000,
            T0 + i * 2_000_000 + 500,
            [1.0, 2.0, 3.0 + i],
            [0.0, 0.0, 0.0, 1.0],
            "base",
            "tcp",
        )
    for i in range(2):
        w.write_tf(
            T0 + i,
            T0 + i + 600,
            [([1.0, 0, 0], [0, 0, 0, 1.0], "world", "base"), ([0, 0, float(i)], [0, 0, 0, 1.0], "base", "tool")],
        )


def _image(h: int = 6, w: int = 8) -> np.ndarray:
    return (np.arange(h * w * 3, dtype=np.uint32).reshape(h, w, 3) * 7 % 251).astype(np.uint8)


def test_roundtrip_every_format(tmp_path: Path, recording_kind: tuple[str, str, str]) -> None:
    fmt, storage, name = recording_kind
    path = tmp_path / name
    rgb = _image()
    png = encode_image(rgb, "png")
    with RecordingWriter(path, fmt, storage) as w:
        _write_known(w)
        w.write_image("/rgb", T0, T0 + 1, rgb, "rgb8")
        w.write_image("/bgr", T0, T0 + 1, rgb, "bgr8")
        w.write_image("/mono", T0, T0 + 1, rgb[:, :, 0], "mono8")
        w.write_compressed_image("/png", T0, T0 + 1, png, fmt="png")
    assert path.exists() and not list(tmp_path.glob(".*partial*")), "temporary folder left behind"

    with open_recording(path) as rec:
        topics = {t.name: t for t in rec.topics}
        assert {k: (v.msgtype, v.count) for k, v in topics.items()} == {
            "/ft": ("geometry_msgs/msg/WrenchStamped", 10),
            "/pose": ("geometry_msgs/msg/PoseStamped", 5),
            "/tcp": ("geometry_msgs/msg/TransformStamped", 5),
            "/tf": ("tf2_msgs/msg/TFMessage", 2),
            "/rgb": ("sensor_msgs/msg/Image", 1),
            "/bgr": ("sensor_msgs/msg/Image", 1),
            "/mono": ("sensor_msgs/msg/Image", 1),
            "/png": ("sensor_msgs/msg/CompressedImage", 1),
        }
        assert rec.start_ns == T0 + 1
        assert rec.end_ns == T0 + 9 * 1_000_000 + 300

        wrenches = list(rec.messages(["/ft"]))
        assert [m.log_t_ns for m in wrenches] == [T0 + i * 1_000_000 + 300 for i in range(10)]
        for i, m in enumerate(wrenches):
            assert M.stamp_ns(m.msg) == T0 + i * 1_000_000
            assert M.frame_id(m.msg) == "sensor"
            np.testing.assert_array_equal(M.wrench6(m.msg), [i, -i, 0.5 * i, 1e-3 * i, 2.0, -3.5])

        for i, m in enumerate(rec.messages(["/pose"])):
            pos, quat = M.pose7(m.msg)
            np.testing.assert_array_equal(pos, [0.1 * i, 0.2, -0.3])
            np.testing.assert_array_equal(quat, [0.0, 0.0, np.sin(0.1 * i), np.cos(0.1 * i)])
            assert M.frame_id(m.msg) == "base"

        tcp = [M.pose7(m.msg)[0][2] for m in rec.messages(["/tcp"])]
        assert tcp == [3.0, 4.0, 5.0, 6.0, 7.0]

        tfs = list(rec.messages(["/tf"]))
        assert M.tf_transforms(tfs[1].msg) == [("world", "base", T0 + 1), ("base", "tool", T0 + 1)]
        tool = M.tf_lookup(tfs[1].msg, "tool")
        assert tool is not None and M.pose7(tool)[0].tolist() == [0.0, 0.0, 1.0]

        images = {m.topic: decode_image(m.msg) for m in rec.messages(["/rgb", "/bgr", "/mono", "/png"])}
        np.testing.assert_array_equal(images["/rgb"], rgb)
        np.testing.assert_array_equal(images["/bgr"], rgb)
        np.testing.assert_array_equal(images["/png"], rgb)
        np.testing.assert_array_equal(images["/mono"], np.repeat(rgb[:, :, :1], 3, axis=2))


def test_all_formats_readable_by_anyreader(tmp_path: Path, recording_kind: tuple[str, str, str]) -> None:
    fmt, storage, name = recording_kind
    path = tmp_path / name
    with RecordingWriter(path, fmt, storage) as w:
        _write_known(w)
    with AnyReader([path]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        forces = [
            reader.deserialize(raw, c.msgtype).wrench.force.x
            for c, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic == "/ft"])
        ]
    assert counts == {"/ft": 10, "/pose": 5, "/tcp": 5, "/tf": 2}
    assert forces == [float(i) for i in range(10)]


def test_mcap_readable_by_mcap_ros2_decoder(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    with RecordingWriter(path) as w:
        _write_known(w)
        w.write_metadata("episode", {"task": "wipe", "seed": "3"})
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        torques = [m.wrench.torque.z for _, ch, _, m in reader.iter_decoded_messages(topics=["/ft"])]
        stamps = [m.header.stamp.nanosec for _, _, _, m in reader.iter_decoded_messages(topics=["/pose"])]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert torques == [-3.5] * 10
    assert stamps == [(T0 + i * 2_000_000) % 1_000_000_000 for i in range(5)]
    assert meta == {"episode": {"task": "wipe", "seed": "3"}}


def test_metadata_roundtrip(tmp_path: Path, recording_kind: tuple[str, str, str]) -> None:
    fmt, storage, name = recording_kind
    path = tmp_path / name
    with RecordingWriter(path, fmt, storage) as w:
        w.write_wrench("/ft", T0, T0, [0] * 6)
        w.write_metadata("episode", {"task": "wipe", "success": True})  # values become strings
    if fmt != "mcap":
        assert sidecar_path(path, "episode").is_file()
    with open_recording(path) as rec:
        assert rec.metadata == {"episode": {"task": "wipe", "success": "True"}}


def test_ros1_header_has_sequence_numbers(tmp_path: Path) -> None:
    path = tmp_path / "a.bag"
    with RecordingWriter(path, "ros1") as w:
        _write_known(w)
    with open_recording(path) as rec:
        assert [m.msg.header.seq for m in rec.messages(["/ft"])] == list(range(10))


def test_exception_leaves_nothing_behind(tmp_path: Path, recording_kind: tuple[str, str, str]) -> None:
    fmt, storage, name = recording_kind
    path = tmp_path / name
    with pytest.raises(RuntimeError, match="boom"):
        with RecordingWriter(path, fmt, storage) as w:
            _write_known(w)
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_existing_path_refused_unless_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    with RecordingWriter(path) as w:
        w.write_wrench("/ft", T0, T0, [1] * 6)
    with pytest.raises(FileExistsError, match="a.mcap"):
        RecordingWriter(path)
    with RecordingWriter(path, overwrite=True) as w:
        w.write_wrench("/ft", T0, T0, [2] * 6)
    with open_recording(path) as rec:
        assert [M.wrench6(m.msg)[0] for m in rec.messages(["/ft"])] == [2.0]


def test_bad_arguments_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="expected 'mcap', 'ros2' or 'ros1', got 'bag'"):
        RecordingWriter(tmp_path / "x", "bag")  # type: ignore[arg-type]
    with RecordingWriter(tmp_path / "a.mcap") as w:
        with pytest.raises(ValueError, match=r"mono8 image: expected uint8 \(H,W\)"):
            w.write_image("/cam", T0, T0, np.zeros((4, 4, 3), np.uint8), "mono8")
        with pytest.raises(ValueError, match="encoding: expected one of"):
            w.write_image("/cam", T0, T0, np.zeros((4, 4, 3), np.uint8), "yuv422")


@pytest.mark.parametrize(("fmt", "bad_s"), [("mcap", 2**31), ("mcap", -(2**31) - 1), ("ros1", 2**31)])
def test_a_stamp_outside_the_time_field_is_a_clear_value_error(tmp_path, fmt, bad_s):
    path = tmp_path / ("r.mcap" if fmt == "mcap" else "r.bag")
    with RecordingWriter(path, fmt) as w:
        with pytest.raises(ValueError, match="stamp_ns: expected .* seconds"):
            w.write_wrench("/w", bad_s * 1_000_000_000, 0, np.zeros(6))
        w.write_wrench("/w", (2**31 - 1) * 1_000_000_000, 0, np.zeros(6))  # the last second that fits
