"""Hostile input at ingest: damaged and oversized images, a renamed header field, inputs that
are not regular files (FIFOs, devices, symlink cycles). Each is a one-line error, a note, or
(with --salvage) a marked episode; none hangs, none stores a damaged frame silently."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from dataset_snapshot import snapshot
from recording_factory import T0_NS, Truth, write_recording
from test_hardening import _error_line, cli

from irdp_data.cli import main as irdp_data_main
from irdp_data.errors import DecodeError
from irdp_data.images import MAX_IMAGE_PIXELS, DamagedImageError, decode_compressed, encode_image
from irdp_data.store import open_dataset
from irdp_data.writers import RecordingWriter

SEC = 1_000_000_000
_SMALL = {"duration_s": 1.5, "camera_hz": 10.0, "wrench_hz": 200.0, "pose_hz": 50.0, "image_wh": (16, 12)}
_BOUND_S = 60  # a hang fails the test instead of the suite


def _texture(k: int, wh: tuple[int, int] = (64, 48)) -> np.ndarray:
    """A detailed frame (JPEG data that fills its entropy-coded segment), different for each k."""
    rng = np.random.default_rng(k)
    return rng.integers(0, 256, (wh[1], wh[0], 3), dtype=np.uint8)


def _write(
    path: Path,
    fmt: str = "mcap",
    frame: Callable[[int, bytes], bytes] = lambda k, jpeg: jpeg,
    setup: Callable[[RecordingWriter], Callable[[RecordingWriter, int, np.ndarray], None]] | None = None,
) -> list[bytes]:
    """1.5 s: JPEG camera at 10 Hz (`frame` may damage frame k's bytes), wrench at 200 Hz, pose
    at 50 Hz. `setup` may give the writer a custom wrench type and return how to write one."""
    frames: list[bytes] = []
    events = sorted(
        [(T0_NS + i * SEC // 10, "c", i) for i in range(16)]
        + [(T0_NS + i * SEC // 200, "w", i) for i in range(301)]
        + [(T0_NS + i * SEC // 50, "p", i) for i in range(76)]
    )
    with RecordingWriter(path, fmt) as w:
        write_wrench = setup(w) if setup is not None else None
        for t, kind, i in events:
            t_s = np.array([(t - T0_NS) / SEC])
            if kind == "c":
                frames.append(frame(i, encode_image(_texture(i), "jpeg", 90)))
                w.write_compressed_image("/camera/image/compressed", t, t, frames[-1])
            elif kind == "w" and write_wrench is not None:
                write_wrench(w, t, Truth.wrench_tcp(t_s)[0])
            elif kind == "w":
                w.write_wrench("/ft_sensor/wrench", t, t, Truth.wrench_tcp(t_s)[0], frame_id="tcp")
            else:
                w.write_pose("/tcp_pose", t, t, Truth.pos(t_s)[0], Truth.quat(t_s)[0])
    return frames


def _cut_scan(jpeg: bytes) -> bytes:
    """The JPEG with a third of its entropy-coded data cut out of the middle (a lost packet):
    libjpeg meets the end marker before the last blocks and warns, OpenCV decodes quietly."""
    sos = jpeg.index(b"\xff\xda")
    start = sos + 2 + int.from_bytes(jpeg[sos + 2 : sos + 4], "big")
    third = (len(jpeg) - 2 - start) // 3
    return jpeg[: start + third] + jpeg[start + 2 * third :]


DAMAGED = (5, 6)


def test_a_damaged_jpeg_is_refused_and_salvage_replaces_it_by_the_frame_before(tmp_path, capsys):
    import cv2

    clean, bad = tmp_path / "clean.mcap", tmp_path / "bad.mcap"
    refs = [cv2.cvtColor(cv2.imdecode(np.frombuffer(f, np.uint8), 1), cv2.COLOR_BGR2RGB) for f in _write(clean)]
    frames = _write(bad, frame=lambda k, jpeg: _cut_scan(jpeg) if k in DAMAGED else jpeg)
    assert cv2.imdecode(np.frombuffer(frames[5], np.uint8), 1) is not None  # OpenCV alone says nothing

    out = tmp_path / "d.zarr"
    assert cli("ingest", clean, "--out", out, "--no-progress") == 0
    before = snapshot(out)
    capsys.readouterr()
    assert cli("ingest", bad, "--out", out, "--no-progress") == 2
    line = _error_line(capsys.readouterr().err)
    assert str(bad) in line and "topic /camera/image/compressed" in line and "damaged" in line
    assert f"t={(T0_NS + 5 * SEC // 10) / 1e9:.6f}s" in line  # the first damaged frame's stamp
    assert snapshot(out) == before

    salvaged = tmp_path / "s.zarr"
    assert cli("ingest", bad, "--out", salvaged, "--no-progress", "--salvage") == 0
    said = capsys.readouterr()
    assert said.err.count("camera frame stamped") == len(DAMAGED), said.err
    ep = open_dataset(salvaged).attrs["episodes"][0]
    assert ep["salvaged"] is True and sum("damaged" in lost for lost in ep["lost"]) == len(DAMAGED)
    stored, reference = open_dataset(salvaged).arrays["camera0_rgb"][:], open_dataset(out).arrays["camera0_rgb"][:]
    for row, ref_row in zip(stored, reference, strict=True):
        k = next(k for k, ref in enumerate(refs) if np.array_equal(ref, ref_row))
        held = max(j for j in range(k + 1) if j not in DAMAGED)  # the frame before a damaged one
        assert np.array_equal(row, refs[held])


def _png_declaring(width: int, height: int) -> bytes:
    """A valid PNG header (CRC included) declaring width x height, then one small IDAT chunk."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(bytes(4096)))


def _jpeg_declaring(width: int, height: int) -> bytes:
    """A small real JPEG whose frame header is edited to declare width x height."""
    jpeg = bytearray(encode_image(_texture(0), "jpeg", 90))
    sof = jpeg.index(b"\xff\xc0")
    jpeg[sof + 5 : sof + 9] = struct.pack(">HH", height, width)
    return bytes(jpeg)


@pytest.mark.parametrize("make", [_jpeg_declaring, _png_declaring], ids=["jpeg", "png"])
def test_an_image_declaring_a_huge_size_is_refused_before_decoding(make):
    t0 = time.perf_counter()
    with pytest.raises(DecodeError, match="declares 65500x65500 pixels"):
        decode_compressed("jpeg", make(65500, 65500), (16, 12), file="f.mcap", topic="/cam", t_ns=0)
    assert time.perf_counter() - t0 < 1.0  # refused from the header, nothing decoded
    side = int(MAX_IMAGE_PIXELS**0.5) + 1
    with pytest.raises(DecodeError, match="expected at most"):
        decode_compressed("png", make(side, side))


def test_a_recording_with_a_huge_declared_frame_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bomb.mcap"
    _write(bad, frame=lambda k, jpeg: _jpeg_declaring(65500, 65500) if k == 3 else jpeg)
    assert cli("ingest", bad, "--out", tmp_path / "d.zarr", "--image-size", "16x12", "--no-progress") == 2
    line = _error_line(capsys.readouterr().err)
    assert "topic /camera/image/compressed" in line and "declares 65500x65500" in line
    assert not (tmp_path / "d.zarr" / "data").exists()


def test_damage_is_told_from_an_undecodable_jpeg():
    jpeg = encode_image(_texture(1), "jpeg", 90)
    with pytest.raises(DamagedImageError, match="damaged"):
        decode_compressed("jpeg", _cut_scan(jpeg))
    assert decode_compressed("jpeg", _cut_scan(jpeg), strict=False).shape == (48, 64, 3)  # libjpeg's best effort
    with pytest.raises(DecodeError, match="undecodable") as err:
        decode_compressed("jpeg", jpeg[:40])
    assert not isinstance(err.value, DamagedImageError)


@pytest.mark.parametrize("fmt", ["mcap", "ros1"])
def test_a_stream_type_with_a_renamed_header_field_is_one_line(tmp_path, capsys, fmt):
    def renamed_header(w: RecordingWriter) -> Callable[[RecordingWriter, int, np.ndarray], None]:
        name = "geometry_msgs/msg/WrenchStamped"
        del w.typestore.fielddefs[name], w.typestore.types[name]  # the recorder's own definition
        w.register_types("std_msgs/Header hdr\ngeometry_msgs/Wrench wrench\n", name)
        vec, wrench, msg = (w.msg_class(f"geometry_msgs/msg/{n}") for n in ("Vector3", "Wrench", "WrenchStamped"))

        def write(w: RecordingWriter, t: int, f: np.ndarray) -> None:
            w.write_raw("/ft_sensor/wrench", name, t, msg(w.header(t, "tcp"), wrench(vec(*f[:3]), vec(*f[3:]))))

        return write

    path = tmp_path / ("hdr.mcap" if fmt == "mcap" else "hdr.bag")
    _write(path, fmt, setup=renamed_header)
    assert cli("ingest", path, "--out", tmp_path / "d.zarr", "--no-progress") == 2
    line = _error_line(capsys.readouterr().err)
    assert "topic /ft_sensor/wrench" in line and "lacks the field header.stamp.sec (it has hdr, wrench)" in line


def _run(*argv: object) -> subprocess.CompletedProcess[str]:
    """The CLI in its own process, bounded: a hang is a failure, not a stuck suite."""
    return subprocess.run(
        [sys.executable, "-m", "irdp_data.cli", *map(str, argv)], capture_output=True, text=True, timeout=_BOUND_S
    )


@pytest.mark.parametrize("source", ["fifo", "/dev/zero", "/dev/urandom"])
@pytest.mark.parametrize("command", ["ingest", "inspect"])
def test_a_fifo_or_a_device_is_refused_without_reading_it(tmp_path, source, command):
    if source == "fifo":
        source = tmp_path / "rec.mcap"
        os.mkfifo(source)
    elif not Path(source).exists():
        pytest.skip(f"{source} is not on this system")
    extra = ["--out", tmp_path / "d.zarr", "--no-progress"] if command == "ingest" else []
    res = _run(command, source, *extra)
    assert res.returncode == 2, res
    assert "Traceback" not in res.stderr and "not a regular file" in res.stdout + res.stderr


def test_a_folder_with_a_symlink_cycle_and_a_fifo_ingests_its_recordings(tmp_path):
    folder = tmp_path / "demos"
    (folder / "sub").mkdir(parents=True)
    write_recording(folder / "sub" / "a.mcap", **_SMALL)
    (folder / "sub" / "up").symlink_to("..")  # demos/sub/up -> demos: a cycle
    (folder / "self").symlink_to(".")
    os.mkfifo(folder / "b.mcap")
    out = tmp_path / "d.zarr"
    res = _run("ingest", folder, "--out", out, "--no-progress")
    assert res.returncode == 0, res
    assert "a FIFO, not a regular file, passed over" in res.stdout + res.stderr
    assert "symlink cycle" in res.stdout + res.stderr
    assert open_dataset(out).n_episodes == 1
    res = _run("ingest", f"{folder}/**/*.mcap", "--out", out, "--no-progress")
    assert res.returncode == 0 and "already in" in res.stdout, res


def test_a_ros2_bag_whose_storage_file_is_a_fifo_is_refused(tmp_path):
    bag = tmp_path / "bag"
    write_recording(bag, "ros2", **_SMALL)
    storage = next(bag.glob("*.mcap"))
    storage.unlink()
    os.mkfifo(storage)
    for command in ("ingest", "inspect"):
        extra = ["--out", tmp_path / "d.zarr", "--no-progress"] if command == "ingest" else []
        res = _run(command, bag, *extra)
        assert res.returncode == 2 and "a FIFO" in res.stdout + res.stderr, res
        assert "Traceback" not in res.stderr


def _children_of(pid: int) -> int:
    """How many processes have `pid` as their parent now (Linux /proc)."""
    count = 0
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            count += fields[1] == str(pid)
    return count


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="counts processes through /proc")
def test_jobs_is_capped_at_the_files_and_the_cores(tmp_path, capsys):
    for name, seconds in (("a", 1.5), ("b", 1.6)):
        write_recording(tmp_path / f"{name}.mcap", **{**_SMALL, "duration_s": seconds})
    out = tmp_path / "d.zarr"
    argv = [sys.executable, "-m", "irdp_data.cli", "ingest", tmp_path / "a.mcap", tmp_path / "b.mcap"]
    proc = subprocess.Popen([*map(str, argv), "--out", str(out), "--no-progress", "--jobs", "16"])
    most = 0
    deadline = time.monotonic() + _BOUND_S
    while proc.poll() is None and time.monotonic() < deadline:
        most = max(most, _children_of(proc.pid))
        time.sleep(0.01)
    assert proc.wait(timeout=_BOUND_S) == 0
    assert 1 <= most <= min(2, os.cpu_count() or 1), most  # two files: never more than two workers
    assert open_dataset(out).n_episodes == 2
    capsys.readouterr()
    with pytest.raises(SystemExit) as done:  # the help, in this process: it is not about the process
        irdp_data_main(["ingest", "--help"])
    assert done.value.code == 0
    assert "at most one per file and per core" in " ".join(capsys.readouterr().out.split())


@pytest.mark.parametrize("index_pos", ["kept", "zero"])
def test_a_cut_off_ros1_bag_is_refused_with_what_to_pass_and_salvaged_from_its_chunks(tmp_path, capsys, index_pos):
    full, cut = tmp_path / "full.bag", tmp_path / "cut.bag"
    write_recording(full, "ros1", **{**_SMALL, "duration_s": 4.0})
    data = full.read_bytes()
    partial = bytearray(data[: len(data) * 3 // 5])  # the recorder died: no index, the last chunk cut
    if index_pos == "zero":  # what `rosbag record` leaves in the bag header until it closes the bag
        at = partial.index(b"index_pos=") + len(b"index_pos=")
        partial[at : at + 8] = bytes(8)
    cut.write_bytes(bytes(partial))
    out = tmp_path / "d.zarr"
    assert cli("ingest", cut, "--out", out, "--no-progress") == 2
    line = _error_line(capsys.readouterr().err)
    assert "without a readable index" in line and "messages readable in its chunks" in line and "--salvage" in line
    assert cli("ingest", cut, "--out", out, "--no-progress", "--salvage") == 0
    assert cli("ingest", full, "--out", tmp_path / "full.zarr", "--no-progress") == 0
    salvaged, whole = open_dataset(out), open_dataset(tmp_path / "full.zarr")
    assert salvaged.attrs["episodes"][0]["salvaged"] is True
    n = salvaged.arrays["timestamp"].shape[0]
    assert 10 <= n < whole.arrays["timestamp"].shape[0]
    for key in ("timestamp", "tcp_pos", "wrench_tcp", "camera0_rgb"):  # what was read equals the whole bag's start
        np.testing.assert_array_equal(salvaged.arrays[key][: n - 1], whole.arrays[key][: n - 1])

    head = tmp_path / "head.bag"
    head.write_bytes(data[:3000])  # the bag header and no chunk
    assert cli("ingest", head, "--out", out, "--no-progress", "--salvage") == 2
    assert "--salvage cannot help" in _error_line(capsys.readouterr().err)


@pytest.mark.parametrize("compression", ["BZ2", "LZ4"])
def test_compressed_chunks_of_a_cut_ros1_bag_are_read_as_far_as_they_go(tmp_path, compression):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from irdp_data.readers.ros1_scan import scan_ros1

    store = get_typestore(Stores.ROS1_NOETIC)
    path = tmp_path / "c.bag"
    writer = Writer(path)
    writer.set_compression(getattr(Writer.CompressionFormat, compression))
    writer.chunk_threshold = 4096  # several chunks
    writer.open()
    conn = writer.add_connection("/n", "std_msgs/msg/UInt32", typestore=store)
    uint32 = store.types["std_msgs/msg/UInt32"]
    for i in range(2000):
        writer.write(conn, T0_NS + i * 1_000_000, store.serialize_ros1(uint32(i), "std_msgs/msg/UInt32"))
    writer.close()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    scan = scan_ros1(path)
    assert len(scan.chunks) >= 2 and 0 < scan.messages < 2000 and scan.stopped is not None
    from irdp_data.readers import open_recording

    with open_recording(path, salvage=True) as rec:
        values = [int(m.msg.data) for m in rec.messages(["/n"])]
    assert values == list(range(len(values))) and len(values) == scan.messages


@pytest.mark.parametrize("size_wh", [None, (20, 15), (7, 5)])
@pytest.mark.parametrize("scaled", [False, True])
def test_strict_jpeg_decoding_gives_opencvs_pixels(size_wh, scaled):
    """The same libjpeg-turbo decode as `cv2.imdecode`, full size and DCT-scaled: datasets
    ingested before keep their pixels."""
    import cv2

    reduced = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}
    from irdp_data.images import jpeg_scale, resize_rgb

    for k, quality in ((2, 90), (3, 60)):
        jpeg = encode_image(_texture(k, (97, 71)), "jpeg", quality)
        scale = jpeg_scale((97, 71), size_wh) if scaled and size_wh else 1
        flag = reduced[scale] if scale > 1 else cv2.IMREAD_COLOR
        bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), flag)
        rgb = cv2.cvtColor(resize_rgb(bgr, size_wh) if size_wh else bgr, cv2.COLOR_BGR2RGB)
        assert np.array_equal(decode_compressed("jpeg", jpeg, size_wh, scaled=scaled), rgb)


def test_decode_threads_are_capped_at_the_cores():
    from irdp_data.ingest.decode import FrameDecoder, usable_cores

    decoder = FrameDecoder(100_000, None, "f.mcap", "/cam")
    try:  # frames held in flight follow the threads: a config's 100000 must not hold 400000 frames
        assert decoder.max_pending == 4 * usable_cores() + 4
    finally:
        decoder.close()
