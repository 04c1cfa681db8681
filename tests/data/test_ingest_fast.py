"""The ingest's fast paths give exactly what the generic paths give.

- struct CDR parsers (readers/_fastcdr.py) against rosbags' deserializer, on the same bytes;
  unusual bytes (big-endian, truncated, bad UTF-8) and custom types fall back to the generic path;
- a whole ingest with the fast parsers equals one without them, array for array, bit for bit;
- the scipy-free wrench rotation equals frames.py; the one-step decode+resize equals decode, resize;
- frames written by store._write_frames are the bytes zarr itself writes.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from recording_factory import write_recording
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from irdp_data import messages as M
from irdp_data import store
from irdp_data.frames import wrench_tcp_to_world, wrench_world_to_tcp
from irdp_data.images import decode_compressed, decode_image, encode_image, resize_rgb
from irdp_data.ingest import ingest_file
from irdp_data.ingest_config import IngestConfig
from irdp_data.readers import _types, open_recording
from irdp_data.readers._fastcdr import fast_parser
from irdp_data.store import DatasetWriter, open_dataset

STORE = get_typestore(Stores.ROS2_HUMBLE)
WRENCH, POSE, IMAGE = (
    "geometry_msgs/msg/WrenchStamped",
    "geometry_msgs/msg/PoseStamped",
    "sensor_msgs/msg/CompressedImage",
)


def _header(frame_id: str, sec: int = 1_700_000_000, nsec: int = 123_456_789):
    return STORE.types["std_msgs/msg/Header"](
        stamp=STORE.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id
    )


def _wrench(frame_id: str, values: list[float]):
    T = STORE.types
    v = [T["geometry_msgs/msg/Vector3"](x=a, y=b, z=c) for a, b, c in (values[:3], values[3:])]
    return T[WRENCH](header=_header(frame_id), wrench=T["geometry_msgs/msg/Wrench"](force=v[0], torque=v[1]))


def _pose(frame_id: str, values: list[float]):
    T = STORE.types
    p = T["geometry_msgs/msg/Point"](x=values[0], y=values[1], z=values[2])
    q = T["geometry_msgs/msg/Quaternion"](x=values[3], y=values[4], z=values[5], w=values[6])
    return T[POSE](header=_header(frame_id), pose=T["geometry_msgs/msg/Pose"](position=p, orientation=q))


def _image(frame_id: str, fmt: str, data: bytes):
    return STORE.types[IMAGE](header=_header(frame_id), format=fmt, data=np.frombuffer(data, np.uint8))


FRAME_IDS = ["", "a", "ab", "tcp", "base", "sensor_link", "ft_sensor_link_x", "\u00e9t\u00e9"]  # every alignment


@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_fast_parsers_equal_rosbags(frame_id: str) -> None:
    rng = np.random.default_rng(len(frame_id))
    values = rng.normal(size=7).tolist()
    parse = fast_parser(STORE.fielddefs, WRENCH)
    raw = STORE.serialize_cdr(_wrench(frame_id, values[:6]), WRENCH)
    msg = STORE.deserialize_cdr(raw, WRENCH)
    assert parse(raw) == (M.stamp_ns(msg), tuple(M.wrench6(msg)))

    parse = fast_parser(STORE.fielddefs, POSE)
    raw = STORE.serialize_cdr(_pose(frame_id, values), POSE)
    msg = STORE.deserialize_cdr(raw, POSE)
    pos, quat = M.pose7(msg)
    assert parse(raw) == (M.stamp_ns(msg), tuple(pos), tuple(quat))

    parse = fast_parser(STORE.fielddefs, IMAGE)
    for fmt in ("", "jpeg", "png", "rgb8; jpeg compressed bgr8"):
        for blob in (b"", b"\xff", b"\xff\xd8\xff\xe0" * 5 + b"z"):
            raw = STORE.serialize_cdr(_image(frame_id, fmt, blob), IMAGE)
            msg = STORE.deserialize_cdr(raw, IMAGE)
            got = parse(raw)
            if fmt == "":  # a zero-length string is left to rosbags
                assert got is None or got[1] == ""
                continue
            assert got[0] == M.stamp_ns(msg) and got[1] == msg.format and bytes(got[2]) == msg.data.tobytes()


def test_fast_parsers_decline_unusual_bytes() -> None:
    parse = fast_parser(STORE.fielddefs, WRENCH)
    raw = bytes(STORE.serialize_cdr(_wrench("tcp", [1, 2, 3, 4, 5, 6]), WRENCH))
    big = bytes(STORE.serialize_cdr(_wrench("tcp", [1, 2, 3, 4, 5, 6]), WRENCH, little_endian=False))
    assert parse(raw) is not None
    assert parse(big) is None  # rosbags reads big-endian CDR: the generic path does
    assert parse(raw[:-1]) is None and parse(raw + b"\0" * 8) is None and parse(b"") is None
    bad = bytearray(raw)
    bad[16] = 0xFF  # frame_id "\xffcp" is not UTF-8: rosbags refuses it, so the parser must not accept it
    assert parse(bytes(bad)) is None
    with pytest.raises(SerdeError):
        STORE.deserialize_cdr(bytes(bad), WRENCH)


def test_custom_definition_of_a_standard_name_gets_no_fast_parser() -> None:
    custom = get_typestore(Stores.EMPTY)
    custom.register(get_types_from_msg("std_msgs/Header header\nfloat32[6] values", WRENCH))
    custom.register(get_types_from_msg("builtin_interfaces/Time stamp\nstring frame_id", "std_msgs/msg/Header"))
    custom.register(get_types_from_msg("int32 sec\nuint32 nanosec", "builtin_interfaces/msg/Time"))
    assert fast_parser(custom.fielddefs, WRENCH) is None
    assert fast_parser(STORE.fielddefs, "sensor_msgs/msg/Image") is None
    assert fast_parser(STORE.fielddefs, WRENCH) is not None


@pytest.mark.parametrize("fmt", ["mcap", "ros2", "ros1"])
def test_ingest_with_fast_parsers_equals_generic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, fmt: str) -> None:
    rec = tmp_path / ("rec.bag" if fmt == "ros1" else "rec.mcap" if fmt == "mcap" else "rec")
    write_recording(rec, fmt, duration_s=2.0, image_wh=(64, 48))
    cfg = IngestConfig(image_size=(32, 24))

    def ingest(out: Path) -> dict[str, np.ndarray]:
        with DatasetWriter(out) as w:
            ingest_file(rec, w, cfg, progress=False)
        ds = open_dataset(out)
        return ds.episode(0)

    with open_recording(rec) as r:
        fast = [c for c in r.readers([t.name for t in r.topics]) if c.fast is not None]
    assert (len(fast) == 3) == (fmt != "ros1")  # ROS 1 bags always take the generic path
    a = ingest(tmp_path / "fast.zarr")
    monkeypatch.setattr(_types, "fast_parser", lambda *args: None)
    with open_recording(rec) as r:
        assert all(c.fast is None for c in r.readers([t.name for t in r.topics]))
    b = ingest(tmp_path / "generic.zarr")
    # parsers that decline every message: the fast handlers hand each one to the generic path
    monkeypatch.setattr(_types, "fast_parser", lambda *args: lambda data: None)
    c = ingest(tmp_path / "declined.zarr")
    assert a.keys() == b.keys() == c.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        np.testing.assert_array_equal(c[key], b[key], err_msg=key)


def test_wrench_rotation_equals_scipy_bit_for_bit() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    q = rng.normal(size=(5000, 4))
    w = rng.normal(size=(5000, 6)) * 7
    for rot, got in (
        (Rotation.from_quat(q), wrench_tcp_to_world(w, q)),
        (Rotation.from_quat(q).inv(), wrench_world_to_tcp(w, q)),
    ):
        assert np.array_equal(got, np.concatenate([rot.apply(w[:, :3]), rot.apply(w[:, 3:])], axis=1))
    one = Rotation.from_quat(q[0])  # one orientation for every row
    np.testing.assert_allclose(
        wrench_tcp_to_world(w, q[0]), np.concatenate([one.apply(w[:, :3]), one.apply(w[:, 3:])], axis=1), atol=1e-12
    )


@pytest.mark.parametrize("kind", ["jpeg", "png"])
@pytest.mark.parametrize("size_wh", [None, (32, 24), (40, 30), (64, 48), (100, 70)])
def test_decode_compressed_equals_decode_then_resize(kind: str, size_wh: tuple[int, int] | None) -> None:
    rng = np.random.default_rng(5)
    import cv2

    rgb = cv2.GaussianBlur(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), (0, 0), 2)
    blob = encode_image(rgb, kind, 90)
    msg = _image("cam", kind, blob)
    want = decode_image(msg)
    if size_wh is not None:
        want = resize_rgb(want, size_wh)
    assert np.array_equal(decode_compressed(kind, memoryview(blob), size_wh), want)


def test_direct_frame_writes_are_zarrs_bytes(tmp_path: Path) -> None:
    import zarr

    from irdp_data.zarr_codecs import IMAGE_CODECS

    rng = np.random.default_rng(7)
    frames = rng.integers(0, 255, (5, 24, 32, 3), dtype=np.uint8)
    frames[1] = 0  # an all-fill-value frame is stored too, and reads back as zeros either way
    rows = {"timestamp": np.arange(5.0), "camera0_rgb": frames}
    with DatasetWriter(tmp_path / "ds.zarr") as w:
        with w.episode({"source": "x", "sha256": "y"}) as ep:
            ep.append(rows)
    ds = open_dataset(tmp_path / "ds.zarr")
    np.testing.assert_array_equal(ds.episode(0)["camera0_rgb"], frames)
    ref = zarr.create_array(
        str(tmp_path / "ref.zarr"),
        shape=frames.shape,
        dtype="uint8",
        chunks=(1, 24, 32, 3),
        compressors=IMAGE_CODECS[-1],
        chunk_key_encoding={"name": "default", "separator": "."},
        config={"write_empty_chunks": True},
    )
    ref[:] = frames
    for i in range(5):
        ours = (tmp_path / "ds.zarr/data/camera0_rgb" / f"c.{i}.0.0.0").read_bytes()
        assert ours == (tmp_path / "ref.zarr" / f"c.{i}.0.0.0").read_bytes()
    assert not list((tmp_path / "ds.zarr").rglob("*.partial"))


def test_parser_layout_struct_sizes() -> None:
    # The CDR layout the parsers assume: 4-byte encapsulation, stamp, string, doubles aligned to 8.
    raw = STORE.serialize_cdr(_wrench("abc", [0.0] * 6), WRENCH)
    assert len(raw) == 4 + 8 + 4 + 4 + 48 and struct.unpack_from("<I", raw, 12)[0] == 4


def _both_orders(rec_path: Path) -> tuple[list, list]:
    with open_recording(rec_path) as r:
        conns = list(r._conns)
        fast = [(k, t, bytes(d)) for k, t, d in r._raw(conns)]
        used_chunks = r._plain_chunks() is not None
        r._plain_chunks = lambda: None  # rosbags' own reader
        slow = [(k, t, bytes(d)) for k, t, d in r._raw(conns)]
    return fast, slow, used_chunks


def test_chunk_reader_equals_rosbags(tmp_path: Path) -> None:
    rec = tmp_path / "rec.mcap"
    write_recording(rec, "mcap", duration_s=2.0, cmd_pose_topic=True, extra_wrench_topic=True, wrench_fault="shuffle")
    fast, slow, used = _both_orders(rec)
    assert used and fast == slow and len(fast) > 1000
    # a subset of connections, too
    with open_recording(rec) as r:
        one = [c for c in r._conns if c.topic == "/ft_sensor/wrench"] or r._conns[:1]
        sub = list(r._raw(one))
        r._plain_chunks = lambda: None
        assert [(k, t, bytes(d)) for k, t, d in r._raw(one)] == [(k, t, bytes(d)) for k, t, d in sub]


def test_ingest_of_the_benchmark_layout_has_every_fast_path(tmp_path: Path) -> None:
    rec = tmp_path / "rec.mcap"
    write_recording(rec, "mcap", duration_s=1.0)
    with open_recording(rec) as r:
        assert r._plain_chunks() is not None
        assert {c.msgtype for c in r.readers([t.name for t in r.topics]) if c.fast is not None} == {WRENCH, POSE, IMAGE}


@pytest.mark.parametrize("overlap", [False, True])
def test_chunk_reader_many_chunks(tmp_path: Path, overlap: bool) -> None:
    from irdp_data.writers import RecordingWriter

    rng = np.random.default_rng(11)
    rec = tmp_path / "big.mcap"
    t0 = 1_700_000_000_000_000_000
    with RecordingWriter(rec, "mcap") as w:
        for i in range(400):
            log_t = t0 + i * 10_000_000
            if overlap and i % 97 == 0:
                log_t -= 2_000_000_000  # logged late: its chunk's time range overlaps earlier ones
            w.write_compressed_image("/cam", t0 + i, log_t, rng.integers(0, 255, 20_000, dtype=np.uint8).tobytes())
            w.write_wrench("/w", t0 + i, log_t, [float(i)] * 6)
            w.write_wrench("/w", t0 + i + 1, log_t, [float(i)] * 6)  # equal log times keep file order
    fast, slow, used = _both_orders(rec)
    assert used is not overlap
    assert fast == slow and len(fast) == 1200


def _image_rows(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "timestamp": np.arange(n) + seed * 1e4,
        "camera0_rgb": rng.integers(0, 255, (n, 24, 64, 3), dtype=np.uint8),  # 4608-byte rows: "large"
        "tcp_pos": rng.normal(size=(n, 3)).astype(np.float32),
    }


def test_small_arrays_written_later_still_commit_whole(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # the small arrays' flush size scaled down 10x (with the rows): the same lag, a tenth of the writes
    monkeypatch.setattr(store, "_SMALL_FLUSH_ROWS", 100)
    path = tmp_path / "ds.zarr"
    a, b = _image_rows(150, 1), _image_rows(70, 2)
    with DatasetWriter(path) as w:
        with w.episode({"source": "a", "sha256": "a"}, flush_rows=8) as ep:
            for i in range(0, 150, 7):
                ep.append({k: v[i : i + 7] for k, v in a.items()})
            # images flushed every 8 rows, the small arrays every 100: they lag, then catch up
            assert ep._written["camera0_rgb"] > ep._written["tcp_pos"] > 0
    with DatasetWriter(path) as w:
        with pytest.raises(RuntimeError):
            with w.episode({"source": "b", "sha256": "b"}, flush_rows=8) as ep:
                ep.append({k: v[:60] for k, v in b.items()})
                raise RuntimeError("bad input")
        with w.episode({"source": "b", "sha256": "b"}, flush_rows=8) as ep:
            ep.append(b)
    ds = open_dataset(path)
    assert ds.episode_ends.tolist() == [150, 220]
    for key in a:
        np.testing.assert_array_equal(ds.episode(0)[key], a[key])
        np.testing.assert_array_equal(ds.episode(1)[key], b[key])
        assert ds.arrays[key].shape[0] == 220
