"""`irdp-data viz RECORDING --save`: every stream at its native message count, gaps and repeats marked."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from viewer_data import viz

from irdp_data.images import encode_image
from irdp_data.readers import open_recording
from irdp_data.writers import RecordingWriter
from viewer import entities as ent
from viewer.recording_view import flag_timing
from viewer.rrd import read_rrd

T0_NS = 1_767_000_000 * 10**9
CAM, RAW_CAM, FT, TCP = "/cam/image/compressed", "/cam2/image_raw", "/ft", "/tcp_pose"
GAP_FRAMES = range(20, 25)  # camera frames never written: a 200 ms gap
REPEATED_FRAME = 41  # same JPEG bytes as frame 40, new stamp
REPEATED_STAMP = 300  # wrench message stamped like the one before


def _write(path: Path, fmt: str) -> dict[str, list]:
    """30 Hz JPEG camera (with a gap and a repeated frame), 10 Hz raw bgr8 camera, 1 kHz wrench, 500 Hz pose."""
    rng = np.random.default_rng(0)
    truth: dict[str, list] = {"cam_blobs": [], "cam_log_t": [], "raw_rgb": [], "wrench": [], "ft_log_t": [], "pos": []}
    with RecordingWriter(path, fmt) as w:
        for i in range(60):
            if i in GAP_FRAMES:
                continue
            blob = (
                truth["cam_blobs"][-1]
                if i == REPEATED_FRAME
                else encode_image(rng.integers(0, 256, (24, 32, 3), np.uint8))
            )
            stamp = T0_NS + i * 33_333_333
            w.write_compressed_image(CAM, stamp, stamp + 4_000_000, blob)
            truth["cam_blobs"].append(blob)
            truth["cam_log_t"].append(stamp + 4_000_000)
        for i in range(20):
            rgb = rng.integers(0, 256, (12, 16, 3), np.uint8)
            w.write_image(RAW_CAM, T0_NS + i * 100_000_000, T0_NS + i * 100_000_000 + 1_000_000, rgb, encoding="bgr8")
            truth["raw_rgb"].append(rgb)
        for i in range(2000):
            stamp = T0_NS + (i - (i == REPEATED_STAMP)) * 1_000_000
            wrench = [0.1 * np.sin(i / 50), 0.0, 6.0 * np.sin(i / 300), 0.01, -0.02, 0.03]
            w.write_wrench(FT, stamp, T0_NS + i * 1_000_000 + 200_000, wrench)
            truth["wrench"].append(wrench)
            truth["ft_log_t"].append(T0_NS + i * 1_000_000 + 200_000)
        for i in range(1000):
            pos = [0.4 + 0.05 * np.cos(i / 100), 0.05 * np.sin(i / 100), 0.2]
            w.write_pose(TCP, T0_NS + i * 2_000_000, T0_NS + i * 2_000_000 + 100_000, pos, [0, 0, 0, 1])
            truth["pos"].append(pos)
    return truth


@pytest.fixture(scope="module", params=["mcap", "ros1"])
def raw(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, dict]:
    tmp = tmp_path_factory.mktemp(f"raw-{request.param}")
    path = tmp / ("demo.mcap" if request.param == "mcap" else "demo.bag")
    truth = _write(path, request.param)
    out = tmp / "raw.rrd"
    assert viz(str(path), "--save", str(out)) == 0
    return path, truth, read_rrd(out)


def test_every_topic_has_its_native_message_count(raw: tuple[Path, dict, dict]) -> None:
    path, _, data = raw
    with open_recording(path) as recording:
        counts = {t.name: t.count for t in recording.topics}
    assert counts == {CAM: 55, RAW_CAM: 20, FT: 2000, TCP: 1000}
    for topic, count in counts.items():
        assert data[f"{ent.raw_stream_path(topic)}/timing/interval_ms"].temporal["Scalars:scalars"].n_rows == count
    assert data[f"{ent.CAMERA}/cam/image/compressed"].temporal["EncodedImage:blob"].n_rows == 55
    assert data[f"{ent.CAMERA}/cam2/image_raw"].temporal["Image:buffer"].n_rows == 20
    assert data["streams/ft/force_n"].temporal["Scalars:scalars"].n_rows == 2000
    assert data["world/poses/tcp_pose"].temporal["Transform3D:translation"].n_rows == 1000


def test_values_equal_the_recording(raw: tuple[Path, dict, dict]) -> None:
    _, truth, data = raw
    blobs = data[f"{ent.CAMERA}/cam/image/compressed"].temporal["EncodedImage:blob"]
    assert [bytes(b.astype(np.uint8)) for b in blobs.values] == truth["cam_blobs"]  # passed through undecoded
    np.testing.assert_array_equal(blobs.times[ent.TIME], truth["cam_log_t"])  # on log time
    raw_frames = data[f"{ent.CAMERA}/cam2/image_raw"].temporal["Image:buffer"].stacked()
    np.testing.assert_array_equal(raw_frames, np.stack(truth["raw_rgb"]).reshape(20, -1))  # bgr8 decoded to RGB
    wrench = np.asarray(truth["wrench"])
    np.testing.assert_allclose(data["streams/ft/force_n"].temporal["Scalars:scalars"].stacked(), wrench[:, :3])
    np.testing.assert_allclose(data["streams/ft/torque_nm"].temporal["Scalars:scalars"].stacked(), wrench[:, 3:])
    norm = data["streams/ft/force_norm_n/norm"].temporal["Scalars:scalars"].stacked()[:, 0]
    np.testing.assert_allclose(norm, np.linalg.norm(wrench[:, :3], axis=1))
    pos = data["world/poses/tcp_pose"].temporal["Transform3D:translation"].stacked()[:, 0]
    np.testing.assert_allclose(pos, truth["pos"], rtol=1e-6)


def test_gaps_and_repeats_are_marked_where_they_happen(raw: tuple[Path, dict, dict]) -> None:
    _, truth, data = raw
    cam_flagged = data["streams/cam/image/compressed/timing/flagged"].temporal["Scalars:scalars"]
    # the frame after the gap (frame 25, the 21st written) and the repeated frame (41, the 37th written)
    np.testing.assert_array_equal(cam_flagged.times[ent.TIME], [truth["cam_log_t"][20], truth["cam_log_t"][36]])
    assert cam_flagged.stacked()[0, 0] == pytest.approx(6 * 33.333333, rel=1e-6)  # the gap's interval [ms]
    ft_flagged = data["streams/ft/timing/flagged"].temporal["Scalars:scalars"]
    np.testing.assert_array_equal(ft_flagged.times[ent.TIME], [truth["ft_log_t"][REPEATED_STAMP]])
    events = data[ent.EVENTS].temporal["TextLog:text"]
    texts = [v[0] for v in events.values]
    assert texts == [f"{FT}: repeated stamp", f"{CAM}: gap of 200.0 ms (median 33.3 ms)", f"{CAM}: repeated frame"]
    assert "streams/tcp_pose/timing/flagged" not in data  # a clean stream has no marks


def test_flag_timing_masks() -> None:
    t = np.array([0, 10, 20, 20, 30, 70, 60, 70]) * 1_000_000
    dt_ms, masks, median = flag_timing(t, gap_factor=2.0)
    assert np.isnan(dt_ms[0]) and median == 10.0
    np.testing.assert_array_equal(np.flatnonzero(masks["gap"]), [5])
    np.testing.assert_array_equal(np.flatnonzero(masks["repeated stamp"]), [3])
    np.testing.assert_array_equal(np.flatnonzero(masks["stamp goes back"]), [6])


def test_unknown_topic_is_one_line_error(
    raw: tuple[Path, dict, dict], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = raw[0]
    assert viz(str(path), "--topics", "/nope", "--save", str(tmp_path / "x.rrd")) == 2
    err = capsys.readouterr().err.strip()
    assert "topic /nope" in err and str(path) in err and "\n" not in err
    assert not (tmp_path / "x.rrd").exists()


def test_topic_subset(raw: tuple[Path, dict, dict], tmp_path: Path) -> None:
    out = tmp_path / "ft.rrd"
    assert viz(str(raw[0]), "--topics", FT, "--save", str(out)) == 0
    data = read_rrd(out)
    assert "streams/ft/force_n" in data and not any(k.startswith(ent.CAMERA) for k in data)


def test_small_blocks_give_the_same_rows(raw: tuple[Path, dict, dict], tmp_path: Path) -> None:
    """Data is sent in blocks to bound memory; block boundaries must not lose, repeat or reorder rows."""
    from irdp_data.readers import open_recording as open_
    from viewer.recording_view import RecordingViewOptions, log_recording, plan_recording
    from viewer.session import record_to_file

    path, truth, whole = raw
    plan = plan_recording(path)
    options = RecordingViewOptions(block_rows=97, block_bytes=5000)

    def log(rec: object) -> None:
        with open_(path) as recording:
            log_recording(rec, recording, plan, options, progress=False)

    blocked = read_rrd(record_to_file(tmp_path / "blocked.rrd", "blocked", plan.blueprint(), log))
    for entity, component in (
        ("streams/ft/force_n", "Scalars:scalars"),
        ("world/poses/tcp_pose", "Transform3D:translation"),
        (f"{ent.CAMERA}/cam/image/compressed", "EncodedImage:blob"),
        (f"{ent.CAMERA}/cam2/image_raw", "Image:buffer"),
    ):
        a, b = whole[entity].temporal[component], blocked[entity].temporal[component]
        np.testing.assert_array_equal(a.times[ent.TIME], b.times[ent.TIME], err_msg=entity)
        assert all(np.array_equal(x, y) for x, y in zip(a.values, b.values, strict=True)), entity


def test_tf_child_frames_become_pose_streams(tmp_path: Path) -> None:
    path = tmp_path / "tf.mcap"
    with RecordingWriter(path, "mcap") as w:
        for i in range(15):
            t = T0_NS + i * 50_000_000
            w.write_tf(
                t,
                t,
                [([0.0, 0.0, 0.01 * i], [0, 0, 0, 1], "base", "tool"), ([0.1, 0.0, 0.0], [0, 0, 0, 1], "base", "cam")],
            )
    out = tmp_path / "tf.rrd"
    assert viz(str(path), "--save", str(out)) == 0
    data = read_rrd(out)
    tool = data["world/poses/tf/tool"].temporal["Transform3D:translation"]
    assert tool.n_rows == 15 and data["world/poses/tf/cam"].temporal["Transform3D:translation"].n_rows == 15
    np.testing.assert_allclose(tool.stacked()[:, 0, 2], 0.01 * np.arange(15), atol=1e-7)
    assert data["streams/tf/timing/interval_ms"].temporal["Scalars:scalars"].n_rows == 15


def test_sim_recording_camera_is_its_jpeg_bytes(tmp_path: Path) -> None:
    """A simulator recording (camera info, /tf, /tf_static beside the streams): the camera goes into the
    .rrd as the recording's own JPEG bytes, so it decodes to exactly the frames the recording holds."""
    from irdp_data.images import decode_jpeg_or_png
    from pipelines.sim.env import make_env
    from pipelines.sim.record import TOPICS, record_episode

    path = tmp_path / "sim.mcap"
    record_episode(make_env("switch_toggle", seed=0, image_size=(48, 40), camera_rate_hz=30), 3, path)
    with open_recording(path) as recording:
        counts = {t.name: t.count for t in recording.topics}
        jpegs = [bytes(m.msg.data) for m in recording.messages([TOPICS["image"]])]
        flange_z = [m.msg.transforms[0].transform.translation.z for m in recording.messages([TOPICS["tf"]])]
    out = tmp_path / "sim.rrd"
    assert viz(str(path), "--save", str(out)) == 0
    data = read_rrd(out)
    blobs = data[f"{ent.CAMERA}/{TOPICS['image'].strip('/')}"].temporal["EncodedImage:blob"]
    got = [bytes(np.asarray(b, np.uint8)) for b in blobs.values]
    assert got == jpegs and len(got) == counts[TOPICS["image"]]
    assert decode_jpeg_or_png(got[-1]).shape == (40, 48, 3)
    for topic in (TOPICS["camera_info"], TOPICS["tf"], TOPICS["tf_static"]):
        assert (
            data[f"{ent.raw_stream_path(topic)}/timing/interval_ms"].temporal["Scalars:scalars"].n_rows == counts[topic]
        )
    flange = data["world/poses/tf/flange"].temporal["Transform3D:translation"].stacked()[:, 0]
    np.testing.assert_allclose(flange[:, 2], flange_z, atol=1e-6)
