"""Live observations and `irdp-data replay`: the rows a robot loop sees equal what the ingest stores."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from recording_factory import T0_NS, Truth, write_recording  # noqa: E402

from irdp_data.cli import main  # noqa: E402
from irdp_data.errors import BadValueError, TimestampError  # noqa: E402
from irdp_data.ingest_config import IngestConfig  # noqa: E402
from irdp_data.live import LiveObservations, StreamLateError  # noqa: E402

MS = 1_000_000

# Camera frames logged 120 ms after their stamp (a slow camera driver), jittered stamps, a causal
# wrench mean and a resize: every stage of the ingest is exercised.
LAGGY = {"latency_s": {"camera": 0.12, "pose": 0.004}, "stamp_jitter_s": 0.0008}
INGEST_FLAGS = ["--wrench-mean", "0.02", "--image-size", "16x12", "--camera-offset", "-0.01"]


def _ingest_and_replay(tmp_path: Path, rec: Path, flags: list[str]) -> tuple[dict, dict]:
    from irdp_data.store import open_dataset

    ds = tmp_path / "ds.zarr"
    assert main(["ingest", str(rec), "--out", str(ds), "--no-progress", *flags]) == 0
    rows_out = tmp_path / "rows.npz"
    assert main(["replay", str(rec), "--dataset", str(ds), "--rows-out", str(rows_out)]) == 0
    stored = open_dataset(ds).episode(0)
    return stored, dict(np.load(rows_out))


@pytest.mark.parametrize(
    "fmt,storage,extra",
    [
        ("mcap", "mcap", {}),
        ("ros2", "sqlite3", {"wrench_fault": "shuffle"}),  # out-of-order wrench stamps put back by the cleaner
        ("ros1", "mcap", {"pose_as": "tf"}),  # the pose composed from /tf + /tf_static
    ],
)
def test_replay_rows_equal_ingested_rows_bit_for_bit(tmp_path: Path, fmt: str, storage: str, extra: dict) -> None:
    rec = tmp_path / ("rec.bag" if fmt == "ros1" else "rec" if fmt == "ros2" else "rec.mcap")
    write_recording(rec, fmt, storage, duration_s=2.0, **LAGGY, **extra)  # type: ignore[arg-type]
    flags = INGEST_FLAGS + (
        ["--pose-topic", "/tf", "--pose-child-frame", "tool0"] if extra.get("pose_as") == "tf" else []
    )
    stored, replayed = _ingest_and_replay(tmp_path, rec, flags)
    assert len(stored["timestamp"]) >= 15
    for key, value in stored.items():
        assert replayed[key].dtype == value.dtype, key
        assert replayed[key].shape == value.shape, key
        assert np.array_equal(replayed[key], value), key  # bit for bit (float32 as stored)
    # each row became complete only after its grid time: the camera's 120 ms lag bounds it below
    lag_ms = (replayed["ready_log_ns"] - replayed["t_ns"]) / MS
    assert lag_ms.min() >= 100.0


def test_replay_force_only_recording(tmp_path: Path) -> None:
    rec = tmp_path / "f.mcap"
    write_recording(rec, duration_s=1.5, camera=None, stamp_jitter_s=0.0005)
    stored, replayed = _ingest_and_replay(tmp_path, rec, ["--no-camera", "--wrench-mean", "0.05"])
    assert "camera0_rgb" not in replayed
    for key, value in stored.items():
        assert np.array_equal(replayed[key], value), key


def _stream(live: LiveObservations, t_end_s: float, *, skip_pose_after_s: float | None = None) -> None:
    """Feed the analytic signals as plain arrays, in stamp order (camera 30 Hz, wrench 500 Hz, pose 100 Hz)."""
    events = []
    for rate, kind in ((30, "camera"), (500, "wrench"), (100, "pose")):
        for k in range(int(t_end_s * rate) + 1):
            events.append((T0_NS + round(k * 1e9 / rate), kind, k))
    for t_ns, kind, k in sorted(events):
        t_s = np.array([(t_ns - T0_NS) / 1e9])
        if kind == "camera":
            live.add_frame(t_ns=t_ns, image=np.full((12, 16, 3), k, np.uint8))
        elif kind == "wrench":
            live.add_wrench(t_ns=t_ns, wrench=Truth.wrench_tcp(t_s)[0])
        elif skip_pose_after_s is None or t_s[0] <= skip_pose_after_s:
            live.add_pose(t_ns=t_ns, pos=Truth.pos(t_s)[0], quat=Truth.quat(t_s)[0])


def test_live_rows_from_plain_arrays_follow_the_contract() -> None:
    live = LiveObservations(IngestConfig(reorder_window_s=0.0))
    assert live.latest() is None
    _stream(live, 1.0)
    row = live.latest()
    assert row is not None
    t_s = (int(row["t_ns"]) - T0_NS) / 1e9
    assert row["tcp_pos"].dtype == np.float32 and row["camera0_rgb"].shape == (12, 16, 3)
    np.testing.assert_allclose(row["tcp_pos"], Truth.pos([t_s])[0], atol=1e-4)
    np.testing.assert_allclose(row["wrench_world"], Truth.wrench_world([t_s])[0], atol=1e-3)
    assert int(row["camera0_rgb"][0, 0, 0]) == int(np.floor(t_s * 30 + 1e-9))  # newest frame at or before t
    assert live.row_at(int(row["t_ns"]))["t_ns"] == row["t_ns"]


def test_live_reports_a_late_stream_and_never_fills_it() -> None:
    live = LiveObservations(IngestConfig(reorder_window_s=0.0))
    with pytest.raises(StreamLateError, match="camera: no message yet"):
        live.row_at(T0_NS)
    _stream(live, 1.0, skip_pose_after_s=0.5)  # the pose driver stops at 0.5 s
    newest = live.latest()
    assert newest is not None and int(newest["t_ns"]) <= T0_NS + 500 * MS
    with pytest.raises(StreamLateError, match="pose: newest stamp"):
        live.row_at(T0_NS + 700 * MS)
    status = live.status(T0_NS + 1000 * MS)
    assert status["pose"]["lag_ms"] == pytest.approx(500.0)
    assert status["wrench"]["lag_ms"] == pytest.approx(0.0)


def test_live_refuses_bad_values_and_stamps_like_the_ingest() -> None:
    live = LiveObservations(IngestConfig(reorder_window_s=0.0, no_camera=True))
    with pytest.raises(BadValueError, match="non-finite wrench"):
        live.add_wrench(t_ns=T0_NS, wrench=[0, 0, np.nan, 0, 0, 0])
    live.reset()
    live.add_wrench(t_ns=T0_NS + 10 * MS, wrench=np.zeros(6))
    with pytest.raises(TimestampError, match="goes back"):
        live.add_wrench(t_ns=T0_NS, wrench=np.zeros(6))
    live.reset()
    live.add_pose(t_ns=T0_NS, pos=[0, 0, 0], quat=[0, 0, 0, 1])
    # A stamp far ahead is held as a suspect outlier; the next stamp, carrying on after it, makes it a jump.
    live.add_pose(t_ns=T0_NS + 2_000 * MS, pos=[0, 0, 0], quat=[0, 0, 0, 1])
    with pytest.raises(TimestampError, match="jump"):
        live.add_pose(t_ns=T0_NS + 2_010 * MS, pos=[0, 0, 0], quat=[0, 0, 0, 1])


def test_live_is_configured_from_a_dataset(tmp_path: Path) -> None:
    rec = tmp_path / "r.mcap"
    write_recording(rec, duration_s=1.0)
    ds = tmp_path / "d.zarr"
    assert (
        main(["ingest", str(rec), "--out", str(ds), "--no-progress", "--image-size", "8x6", "--wrench-sign", "-1"]) == 0
    )
    live = LiveObservations.from_dataset(ds, reorder_window_s=0.0)
    assert live.cfg.image_size == (8, 6) and live.cfg.wrench_sign == -1 and live.cfg.reorder_window_s == 0.0
    assert not live.correction.active
    # a session's fresh calibration (FT.yaml's mapping) on top of the stored configuration
    tared = LiveObservations.from_dataset(ds, ft_calibration={"bias": [1, 2, 3, 0, 0, 0]}, sensor_offset=(0, 0, 0.1))
    assert tared.correction.calibration.bias[:3] == (1.0, 2.0, 3.0)
    assert tared.correction.mount.tcp_pos_m == (0.0, 0.0, 0.1)


@pytest.mark.parametrize(
    "name,flags",
    [
        ("dlo_fr3_calib_1309.bag", ["--image-size", "96x54"]),  # FrankaState (wrench + pose in one message), 1080p JPEG
        (
            "pnpush_St_block_Test_st_1.bag",
            ["--no-camera", "--wrench-topic", "/netft_data", "--pose-topic", "/tip_pose"],
        ),
        (  # the bias from the still start: the first rows wait for it, live as in the ingest
            "pnpush_St_block_Test_st_1.bag",
            ["--no-camera", "--wrench-topic", "/netft_data", "--pose-topic", "/tip_pose", "--wrench-bias", "auto"],
        ),
        pytest.param(
            "tera_iiwa_forearm_r2.bag", ["--no-camera", "--wrench-mean", "0.02"], marks=pytest.mark.slow
        ),  # 3367 reordered stamps
    ],
)
def test_replay_equals_ingest_on_real_recordings(
    tmp_path: Path, real_recordings: Path, name: str, flags: list[str]
) -> None:
    stored, replayed = _ingest_and_replay(tmp_path, real_recordings / name, flags)
    for key, value in stored.items():
        assert np.array_equal(replayed[key], value), key


def test_replay_equals_ingest_with_a_sensor_calibration(tmp_path: Path) -> None:
    """--ft-calibration and --sensor-offset are stored with the dataset; replay applies them bit for bit."""
    rec = tmp_path / "r.mcap"
    write_recording(rec, duration_s=1.5, camera=None)
    ft = tmp_path / "ft.yaml"
    ft.write_text(
        "ft_calibration:\n  bias: [0.5, -0.2, 1.0, 0.01, 0.02, -0.01]\n  tool_mass_kg: 0.3\n  tool_com_m: [0, 0, 0.04]\n"
    )
    flags = ["--no-camera", "--ft-calibration", str(ft), "--sensor-offset", "0,0,0.05"]
    stored, replayed = _ingest_and_replay(tmp_path, rec, flags)
    (tmp_path / "plain").mkdir()
    plain, _ = _ingest_and_replay(tmp_path / "plain", rec, ["--no-camera"])
    for key, value in stored.items():
        assert np.array_equal(replayed[key], value), key
    assert np.abs(stored["wrench_tcp"] - plain["wrench_tcp"]).max() > 0.5  # the calibration was applied


def test_live_applies_the_configured_calibration() -> None:
    from irdp_data.ft_calibration import FtCalibration, Mount, gravity_wrench, sensor_rotations, to_tcp

    cal = FtCalibration(bias=(1.0, 0.0, -2.0, 0.0, 0.1, 0.0), tool_mass_kg=0.5, tool_com_m=(0.0, 0.01, 0.03))
    live = LiveObservations(IngestConfig(no_camera=True, ft_calibration=cal, sensor_offset=(0.0, 0.0, 0.1)))
    quat = np.array([1.0, 0.0, 0.0, 0.0])  # tool pointing down
    contact = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])  # pushing up at the sensor origin
    mount = Mount((0.0, 0.0, 0.1))
    reading = contact + gravity_wrench(sensor_rotations(quat[None], mount), 0.5, np.array(cal.tool_com_m))[0] + cal.bias
    for k in range(12):
        t = T0_NS + k * 50_000_000
        live.add_wrench(t_ns=t, wrench=reading)
        live.add_pose(t_ns=t, pos=np.zeros(3), quat=quat)
    row = live.latest()
    assert row is not None
    np.testing.assert_allclose(row["wrench_tcp"], to_tcp(contact[None], mount)[0], atol=1e-5)


def test_live_fed_from_driver_threads_gives_the_same_rows_as_one_thread() -> None:
    """Each stream on its own thread (in stamp order), rows read while they feed: the rows do not
    depend on how the streams interleave."""
    import threading

    def samples(rate: float, kind: str) -> list:
        out = []
        for k in range(int(1.5 * rate) + 1):
            t_ns = T0_NS + round(k * 1e9 / rate)
            t_s = np.array([(t_ns - T0_NS) / 1e9])
            if kind == "camera":
                out.append(("add_frame", {"t_ns": t_ns, "image": np.full((12, 16, 3), k, np.uint8)}))
            elif kind == "wrench":
                out.append(("add_wrench", {"t_ns": t_ns, "wrench": Truth.wrench_tcp(t_s)[0]}))
            else:
                out.append(("add_pose", {"t_ns": t_ns, "pos": Truth.pos(t_s)[0], "quat": Truth.quat(t_s)[0]}))
        return out

    streams = [samples(30, "camera"), samples(500, "wrench"), samples(100, "pose")]
    cfg = IngestConfig(reorder_window_s=0.0, wrench_mean_s=0.03)

    one = LiveObservations(cfg)
    for name, kw in sorted((s for st in streams for s in st), key=lambda s: s[1]["t_ns"]):
        getattr(one, name)(**kw)
    want = one.pop_rows()

    live = LiveObservations(cfg, history=1000)
    threads = [threading.Thread(target=lambda st=st: [getattr(live, n)(**kw) for n, kw in st]) for st in streams]
    got = []
    for th in threads:
        th.start()
    while any(th.is_alive() for th in threads):
        rows = live.pop_rows()
        if rows is not None:
            got.append(rows)
    for th in threads:
        th.join()
    rest = live.pop_rows()
    got += [rest] if rest is not None else []
    assert want is not None and len(want["timestamp"]) == 15  # 0 .. 1.4 s: the row at 1.5 s waits for a later sample
    for key, value in want.items():
        assert np.array_equal(np.concatenate([g[key] for g in got]), value), key


def test_grid_rows_have_the_same_float64_bits_however_they_are_taken() -> None:
    """Rows taken after every sample (live) or in a few large batches (the ingest) are the same
    float64 values, also where grid times fall on sample stamps and with a causal wrench mean
    (GridSync waits for a sample after t; causal_mean sums each row's own window)."""
    from irdp_data.sync import GridSync

    def run(take_every: int) -> list:
        sync = GridSync(rate_hz=10.0, camera=True, wrench_mean_ns=30 * MS)
        events = [(T0_NS + k * 50 * MS, "camera", k) for k in range(31)]  # grid times are stamps of every stream
        events += [(T0_NS + k * 10 * MS, "pose", k) for k in range(151)]
        events += [(T0_NS + k * 2 * MS, "wrench", k) for k in range(751)]
        batches = []
        for n, (t, kind, k) in enumerate(sorted(events)):
            t_s = np.array([(t - T0_NS) / 1e9])
            if kind == "camera":
                sync.add_frame(t, k)
            elif kind == "pose":
                # q and -q alternate (drivers that canonicalise w >= 0 flip the sign): a row at a
                # sample's stamp must be that sample, not the far end of the previous interval
                sync.add_pose(t, Truth.pos(t_s)[0].tolist(), ((-1) ** k * Truth.quat(t_s)[0]).tolist())
            else:
                sync.add_wrench(t, Truth.wrench_tcp(t_s)[0].tolist())
            if n % take_every == 0:
                while (b := sync.pop_ready()) is not None:
                    batches.append(b)
        sync.finish()
        while (b := sync.pop_ready()) is not None:
            batches.append(b)
        return batches

    live, batched = run(1), run(997)
    assert len(batched) < len(live)
    for key in ("t_ns", "tcp_pos", "tcp_quat", "wrench", "frame_ids"):
        a = np.concatenate([getattr(b, key) for b in live])
        b = np.concatenate([getattr(b, key) for b in batched])
        assert a.dtype == b.dtype and np.array_equal(a, b), key
