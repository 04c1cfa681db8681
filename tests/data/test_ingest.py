"""`irdp-data ingest` / `info` and `ingest_file` on recordings with analytic ground truth."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from dataset_snapshot import snapshot
from recording_factory import T0_NS, Truth, frame_index, write_recording
from scipy.spatial.transform import Rotation

from irdp_data.cli_runner import run_cli
from irdp_data.compliance import StiffnessParams, adaptive_stiffness, virtual_target
from irdp_data.errors import AmbiguousStreamError, DatasetError, MissingStreamError
from irdp_data.ingest import ingest_file
from irdp_data.ingest_config import IngestConfig
from irdp_data.store import DatasetWriter, open_dataset

SEC = 1_000_000_000


def cli(*argv: str) -> int:
    """`irdp-data` with the subcommands of this area (the dispatch code is the real one)."""
    return run_cli("irdp-data", "test", {"ingest": "irdp_data.ingest", "info": "irdp_data.info"}, [*map(str, argv)])


def check_against_truth(ep: dict[str, np.ndarray], truth: Truth, image_wh: tuple[int, int] | None = (32, 24)) -> None:
    t_s = ep["timestamp"] - T0_NS / SEC
    assert np.all(np.diff(ep["timestamp"]) > 0)
    np.testing.assert_allclose(np.diff(ep["timestamp"]), 0.1, atol=1e-6)
    np.testing.assert_allclose(ep["tcp_pos"], Truth.pos(t_s), atol=1e-5)
    err = Rotation.from_quat(ep["tcp_quat"]) * Truth.rot(t_s).inv()
    assert np.max(err.magnitude()) < 1e-4
    np.testing.assert_allclose(ep["wrench_world"], Truth.wrench_world(t_s), atol=2e-3)
    np.testing.assert_allclose(ep["wrench_tcp"], Truth.wrench_tcp(t_s), atol=2e-3)
    k = adaptive_stiffness(ep["wrench_world"][:, :3])
    np.testing.assert_allclose(ep["stiffness"], k, rtol=1e-5)
    np.testing.assert_allclose(
        ep["virtual_target"], virtual_target(ep["tcp_pos"], ep["wrench_world"][:, :3], k), atol=1e-6
    )
    if image_wh is None:
        assert "camera0_rgb" not in ep
        return
    assert ep["camera0_rgb"].shape[1:] == (image_wh[1], image_wh[0], 3)
    # The newest frame at or before each grid time, never a later one.
    t_grid_ns = T0_NS + np.round(t_s * SEC).astype(np.int64)
    expected = np.searchsorted(truth.camera_stamps_ns, t_grid_ns, side="right") - 1
    assert [frame_index(img) for img in ep["camera0_rgb"]] == expected.tolist()


def test_every_format_matches_the_ground_truth(tmp_path, recording_kind):
    fmt, storage, name = recording_kind
    rec = tmp_path / name
    truth = write_recording(rec, fmt, storage, duration_s=2.0)
    out = tmp_path / "d.zarr"
    assert cli("ingest", rec, "--out", out) == 0
    ds = open_dataset(out)
    ep = ds.episode(0)
    check_against_truth(ep, truth)
    # The grid starts at the first instant all streams have data (pose at 0.05 s) and ends at the last.
    assert ep["timestamp"][0] == pytest.approx(T0_NS / SEC + 0.05, abs=1e-6)
    assert len(ep["timestamp"]) == 20
    prov = ds.episode_info(0)
    assert prov["format"] == {"mcap": "mcap", "ros2": f"ros2-{storage}", "ros1": "ros1"}[fmt]
    assert prov["topics"] == {"camera": "/camera/image/compressed", "wrench": "/ft_sensor/wrench", "pose": "/tcp_pose"}
    assert len(prov["sha256"]) == 64 and prov["source"] == str(rec.resolve())
    assert prov["rates_hz"] == {"camera": 30.0, "wrench": 500.0, "pose": 100.0}
    assert prov["sync_report"]["camera"]["frames_used"] == 20
    assert ds.attrs["ingest_config"]["rate_hz"] == 10.0
    assert ds.attrs["stiffness_params"] == {k: float(v) for k, v in vars(StiffnessParams()).items()}


@pytest.mark.parametrize("camera", ["png", "rgb8", "bgr8", "mono8"])
def test_image_encodings_and_resize(tmp_path, camera):
    rec = tmp_path / "r.mcap"
    truth = write_recording(rec, duration_s=1.0, camera=camera, image_wh=(40, 30))
    assert cli("ingest", rec, "--out", tmp_path / "d.zarr", "--image-size", "20x10") == 0
    ep = open_dataset(tmp_path / "d.zarr").episode(0)
    if camera == "mono8":  # grey: every channel holds the red level of the frame colour
        assert np.all(ep["camera0_rgb"][..., 0] == ep["camera0_rgb"][..., 2])
        return
    check_against_truth(ep, truth, image_wh=(20, 10))


def test_slow_camera_and_late_logged_streams(tmp_path):
    # A 4 Hz camera started late and logged 200 ms after its stamps: rows reuse frames, never future ones.
    rec = tmp_path / "r.mcap"
    truth = write_recording(rec, duration_s=2.0, camera_hz=4.0, camera_start_s=0.3, latency_s={"camera": 0.2})
    assert cli("ingest", rec, "--out", tmp_path / "d.zarr") == 0
    ds = open_dataset(tmp_path / "d.zarr")
    ep = ds.episode(0)
    assert ep["timestamp"][0] == pytest.approx(T0_NS / SEC + 0.3, abs=1e-6)
    check_against_truth(ep, truth)
    assert ds.episode_info(0)["sync_report"]["camera"]["rows_repeating_frame"] > 0


def test_wrench_sign_frame_and_per_stream_offsets(tmp_path):
    rec = tmp_path / "r.mcap"
    write_recording(rec, duration_s=1.5, camera=None)
    flipped = tmp_path / "flipped.zarr"
    assert cli("ingest", rec, "--out", flipped, "--no-camera", "--wrench-sign", "-1") == 0
    ep = open_dataset(flipped).episode(0)
    t_s = ep["timestamp"] - T0_NS / SEC
    np.testing.assert_allclose(ep["wrench_world"], -Truth.wrench_world(t_s), atol=2e-3)
    assert np.all(ep["virtual_target"][:, 2] > ep["tcp_pos"][:, 2])  # the sign carries into the target
    # A sensor that reports in the world frame.
    world = tmp_path / "world.mcap"
    truth = write_recording(world, duration_s=1.5, camera=None, wrench_in_world=True)
    assert cli("ingest", world, "--out", tmp_path / "w.zarr", "--no-camera", "--wrench-frame", "world") == 0
    check_against_truth(open_dataset(tmp_path / "w.zarr").episode(0), truth, image_wh=None)
    # A wrench offset of +0.2 s: the stored wrench at t is the recorded one at t - 0.2 s.
    assert cli("ingest", rec, "--out", tmp_path / "off.zarr", "--no-camera", "--wrench-offset", "0.2") == 0
    ep = open_dataset(tmp_path / "off.zarr").episode(0)
    t_s = ep["timestamp"] - T0_NS / SEC
    assert t_s[0] == pytest.approx(0.2, abs=1e-6)
    np.testing.assert_allclose(ep["wrench_tcp"], Truth.wrench_tcp(t_s - 0.2), atol=2e-3)


@pytest.mark.parametrize("pose_as", ["transform", "tf"])
def test_pose_from_transforms_and_tf(tmp_path, pose_as):
    rec = tmp_path / "r.bag"
    truth = write_recording(rec, "ros1", duration_s=1.5, pose_as=pose_as)
    out = tmp_path / "d.zarr"
    if pose_as == "tf":
        with pytest.raises(MissingStreamError, match="--pose-child-frame"):
            with DatasetWriter(out) as w:
                ingest_file(rec, w, IngestConfig(), progress=False)
        with pytest.raises(MissingStreamError, match="no transform with child frame 'gripper'"):
            with DatasetWriter(out) as w:
                ingest_file(rec, w, IngestConfig(pose_topic="/tf", pose_child_frame="gripper"), progress=False)
        # tool0 hangs under flange, flange under base: the chain is composed up to the root.
        assert cli("ingest", rec, "--out", out, "--pose-topic", "/tf", "--pose-child-frame", "tool0") == 0
    else:
        assert cli("ingest", rec, "--out", out) == 0
    check_against_truth(open_dataset(out).episode(0), truth)


def test_topic_choice_passes_over_commands_and_refuses_ambiguity(tmp_path, capsys):
    rec = tmp_path / "r.mcap"
    truth = write_recording(rec, duration_s=1.0, cmd_pose_topic=True, extra_wrench_topic=True)
    out = tmp_path / "d.zarr"
    with pytest.raises(AmbiguousStreamError) as err:
        with DatasetWriter(out) as w:
            ingest_file(rec, w, IngestConfig(), progress=False)
    assert "/ft_sensor/raw, /ft_sensor/wrench" in str(err.value) and "--wrench-topic" in str(err.value)
    assert not out.exists()
    assert cli("ingest", rec, "--out", out, "--wrench-topic", "/ft_sensor/wrench") == 0
    assert "chose /tcp_pose (measured) over command topic(s) /tcp_pose_cmd" in capsys.readouterr().err
    check_against_truth(open_dataset(out).episode(0), truth)


def test_stamp_repairs_are_announced_and_keep_the_values_right(tmp_path, capsys):
    for fault in ("repeat", "shuffle"):
        rec = tmp_path / f"{fault}.mcap"
        truth = write_recording(rec, duration_s=1.5, wrench_fault=fault)
        assert cli("ingest", rec, "--out", tmp_path / f"{fault}.zarr") == 0
        ds = open_dataset(tmp_path / f"{fault}.zarr")
        check_against_truth(ds.episode(0), truth)
        st = ds.episode_info(0)["sync_report"]["streams"]["wrench"]
        err = capsys.readouterr().err
        if fault == "repeat":
            assert st["duplicates_dropped"] == 76 and "76 repeated header stamps dropped" in err
        else:
            assert st["reordered"] == 38 and "38 header stamps arrived out of order" in err
        assert ds.episode_info(0)["warnings"]


def _bad_inputs(tmp_path: Path) -> dict[str, tuple[Path, str, list[str]]]:
    """name -> (recording, expected message part, extra flags)."""
    bad: dict[str, tuple[Path, str, list[str]]] = {}
    (tmp_path / "empty.mcap").write_bytes(b"")
    bad["empty"] = (tmp_path / "empty.mcap", "empty file", [])
    (tmp_path / "notes.mcap").write_text("just some notes, not a recording\n")
    bad["not-mcap"] = (tmp_path / "notes.mcap", "not an MCAP file", [])
    full = tmp_path / "full.mcap"
    write_recording(full, duration_s=1.0)
    (tmp_path / "truncated.mcap").write_bytes(full.read_bytes()[:2000])
    bad["truncated"] = (tmp_path / "truncated.mcap", "truncated", [])
    write_recording(tmp_path / "nocam.mcap", duration_s=1.0, camera=None)
    bad["missing camera"] = (tmp_path / "nocam.mcap", "no camera stream (use --no-camera", [])
    # Frame 16 (0.533 s) is the newest at the 0.55 s grid row (frames the grid skips are never decoded).
    write_recording(tmp_path / "img.mcap", duration_s=1.0, bad_image_at_s=0.54)
    bad["undecodable image"] = (
        tmp_path / "img.mcap",
        "topic /camera/image/compressed, t=1700000000.533333s: undecodable",
        [],
    )
    write_recording(tmp_path / "nan.mcap", duration_s=1.0, nan_wrench_at_s=0.4)
    bad["nan wrench"] = (tmp_path / "nan.mcap", "topic /ft_sensor/wrench, t=1700000000.400000s: non-finite wrench", [])
    write_recording(tmp_path / "back.mcap", duration_s=1.0, wrench_fault="backwards")
    bad["backwards"] = (tmp_path / "back.mcap", "topic /ft_sensor/wrench, t=1699999999.5", [])
    write_recording(tmp_path / "jump.mcap", duration_s=1.0, wrench_fault="jump")
    bad["jump"] = (tmp_path / "jump.mcap", "topic /ft_sensor/wrench, t=1700000002.5", [])
    bad["missing file"] = (tmp_path / "nowhere.mcap", "no such file", [])
    bad["unknown topic"] = (full, "no wrench topic /nope", ["--wrench-topic", "/nope"])
    return bad


def test_every_bad_input_is_one_line_and_leaves_the_dataset_unchanged(tmp_path, capsys):
    out = tmp_path / "d.zarr"
    good = tmp_path / "good.mcap"
    write_recording(good, duration_s=1.0, camera_hz=15.0)
    assert cli("ingest", good, "--out", out) == 0
    before = snapshot(out)
    capsys.readouterr()
    for name, (rec, expected, flags) in _bad_inputs(tmp_path).items():
        code = cli("ingest", rec, "--out", out, "--no-progress", *flags)
        err = capsys.readouterr().err
        lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
        assert code == 2, name
        assert len(lines) == 1 and expected in lines[0] and str(rec) in lines[0], (name, err)
        assert "Traceback" not in err, name
        assert snapshot(out) == before, name
    assert [p.name for p in tmp_path.glob(".d.zarr*")] == []  # no temporary folders nor lock file left


def test_reingest_is_skipped_and_skip_bad_carries_on(tmp_path, capsys):
    out = tmp_path / "d.zarr"
    a, b = tmp_path / "a.mcap", tmp_path / "b.bag"
    write_recording(a, duration_s=1.0)
    write_recording(b, "ros1", duration_s=1.2)
    (tmp_path / "bad.mcap").write_text("junk")
    assert cli("ingest", a, "--out", out) == 0
    copy = tmp_path / "copy-of-a.mcap"
    copy.write_bytes(a.read_bytes())
    code = cli("ingest", copy, tmp_path / "bad.mcap", b, "--out", out, "--skip-bad")
    text = capsys.readouterr()
    assert code == 1
    assert f"skipped {copy}: already in {out} as episode 0" in text.out
    assert "1 ingested (12 steps), 1 skipped, 1 failed" in text.out and "failed: " in text.err
    ds = open_dataset(out)
    assert ds.n_episodes == 2 and [Path(e["source"]).name for e in ds.attrs["episodes"]] == ["a.mcap", "b.bag"]
    # Without --skip-bad the batch stops at the bad file, after committing the good one before it.
    c = tmp_path / "c.mcap"
    write_recording(c, duration_s=1.0, camera_hz=10.0)
    assert cli("ingest", c, tmp_path / "bad.mcap", a, "--out", out) == 2
    assert open_dataset(out).n_episodes == 3


def test_config_file_plus_overrides_are_stored_and_applied(tmp_path):
    rec = tmp_path / "r.mcap"
    write_recording(rec, duration_s=2.0, camera=None)
    cfg = tmp_path / "ingest.yaml"
    cfg.write_text("rate_hz: 20\nno_camera: true\nstiffness:\n  f_max_n: 4.0\n  k_min_n_per_m: 300\n")
    out = tmp_path / "d.zarr"
    assert cli("ingest", rec, "--out", out, "--config", cfg, "--rate", "5", "--k-min", "250") == 0
    ds = open_dataset(out)
    stored = ds.attrs["ingest_config"]
    assert stored["rate_hz"] == 5.0 and stored["no_camera"] is True
    assert stored["stiffness"] == {**vars(StiffnessParams()), "f_max_n": 4.0, "k_min_n_per_m": 250.0}
    ep = ds.episode(0)
    np.testing.assert_allclose(np.diff(ep["timestamp"]), 0.2, atol=1e-6)
    params = StiffnessParams(f_max_n=4.0, k_min_n_per_m=250.0)
    np.testing.assert_allclose(ep["stiffness"], adaptive_stiffness(ep["wrench_world"][:, :3], params), rtol=1e-5)
    assert ep["stiffness"].min() == pytest.approx(250.0)  # the 5 N peaks saturate at the new k_min
    # A TOML file works the same; a dataset refuses episodes ingested at another rate.
    toml = tmp_path / "ingest.toml"
    toml.write_text("rate_hz = 10.0\nno_camera = true\n[stiffness]\nf_max_n = 4.0\n")
    other = tmp_path / "other.mcap"
    write_recording(other, duration_s=1.0, camera=None)
    before = snapshot(out)
    assert cli("ingest", other, "--out", out, "--config", toml) == 2
    assert snapshot(out) == before
    with pytest.raises(DatasetError, match="rate_hz=5.0, got rate_hz=10.0"):
        with DatasetWriter(out) as w:
            ingest_file(other, w, IngestConfig(rate_hz=10.0, no_camera=True), progress=False)
    assert cli("ingest", other, "--out", tmp_path / "toml.zarr", "--config", toml) == 0
    assert open_dataset(tmp_path / "toml.zarr").attrs["ingest_config"]["stiffness"]["f_max_n"] == 4.0
    assert cli("ingest", rec, "--out", tmp_path / "t.zarr", "--config", tmp_path / "bad.yaml") == 2
    (tmp_path / "bad.yaml").write_text("rate_hz: fast\n")
    assert cli("ingest", rec, "--out", tmp_path / "t.zarr", "--config", tmp_path / "bad.yaml") == 2
    assert not (tmp_path / "t.zarr").exists()
    # --set overrides the file and yields to the flags, as on every tool.
    sets = ["--set", "stiffness.f_max_n=3.0", "--set", "rate_hz=20", "--set", "stiffness.k_min_n_per_m=400"]
    assert cli("ingest", rec, "--out", tmp_path / "s.zarr", "--config", cfg, *sets, "--k-min", "250") == 0
    stored = open_dataset(tmp_path / "s.zarr").attrs["ingest_config"]
    assert stored["rate_hz"] == 20.0 and stored["stiffness"]["f_max_n"] == 3.0
    assert stored["stiffness"]["k_min_n_per_m"] == 250.0
    assert cli("ingest", rec, "--out", tmp_path / "u.zarr", "--set", "rate_hz") == 2
    assert cli("ingest", rec, "--out", tmp_path / "u.zarr", "--set", "rate=5") == 2  # unknown key
    assert not (tmp_path / "u.zarr").exists()


def test_parallel_jobs_store_the_same_episodes(tmp_path):
    recs = []
    for i, fmt in enumerate(("mcap", "ros1", "mcap")):
        recs.append(tmp_path / f"r{i}.{'bag' if fmt == 'ros1' else 'mcap'}")
        write_recording(recs[-1], fmt, duration_s=1.0 + 0.3 * i)
    (tmp_path / "bad.mcap").write_text("junk")
    serial, parallel = tmp_path / "serial.zarr", tmp_path / "parallel.zarr"
    assert cli("ingest", *recs, "--out", serial) == 0
    assert cli("ingest", *recs, tmp_path / "bad.mcap", "--out", parallel, "--jobs", "2", "--skip-bad") == 1
    s, p = open_dataset(serial), open_dataset(parallel)
    assert p.n_episodes == 3 and sorted(p.episode_lengths.tolist()) == sorted(s.episode_lengths.tolist())
    by_sha = {e["sha256"]: i for i, e in enumerate(s.attrs["episodes"])}
    for j, info in enumerate(p.attrs["episodes"]):
        a, b = s.episode(by_sha[info["sha256"]]), p.episode(j)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
        assert info["sync_report"] == s.episode_info(by_sha[info["sha256"]])["sync_report"]
    assert not [q for q in tmp_path.iterdir() if ".stage-" in q.name or ".tmp-" in q.name]
    assert cli("ingest", *recs, "--out", parallel, "--jobs", "2") == 0  # all skipped
    assert open_dataset(parallel).n_episodes == 3


def _ingest_proc(rec: Path, out: Path) -> subprocess.Popen:
    code = (
        "import sys; from irdp_data.cli_runner import run_cli; "
        "sys.exit(run_cli('irdp-data', '', {'ingest': 'irdp_data.ingest'}, sys.argv[1:]))"
    )
    return subprocess.Popen(
        [sys.executable, "-c", code, "ingest", str(rec), "--out", str(out), "--no-progress", "--decode-threads", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_kill_9_in_the_middle_of_an_episode_and_two_concurrent_ingests(tmp_path):
    out = tmp_path / "d.zarr"
    small = tmp_path / "small.mcap"
    write_recording(small, duration_s=1.0, image_wh=(64, 48))
    assert cli("ingest", small, "--out", out) == 0
    before = snapshot(out)
    long = tmp_path / "long.mcap"
    write_recording(long, duration_s=40.0, camera_hz=15.0, wrench_hz=200.0, pose_hz=50.0, image_wh=(64, 48))
    proc = _ingest_proc(long, out)
    rows = out / "data" / "tcp_pos" / "zarr.json"
    deadline = time.time() + 60
    # Wait until the episode has rows on disk past the committed end, then kill -9.
    while time.time() < deadline and json.loads(rows.read_text())["shape"][0] <= 10:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    assert (out / ".irdp_journal.json").exists()
    assert snapshot(out) == before  # readers never see the half-written episode
    # Two ingests at once (one of them must first roll the crashed episode back).
    other = tmp_path / "other.bag"
    write_recording(other, "ros1", duration_s=3.0, image_wh=(64, 48))
    procs = [_ingest_proc(long, out), _ingest_proc(other, out)]
    results = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], results
    assert "rolling back" in "".join(o + e for o, e in results)
    ds = open_dataset(out)
    assert ds.n_episodes == 3
    assert sorted(Path(e["source"]).name for e in ds.attrs["episodes"][1:]) == ["long.mcap", "other.bag"]
    np.testing.assert_array_equal(ds.episode(0)["tcp_pos"], np.frombuffer(before["tcp_pos"], np.float32).reshape(-1, 3))
    assert sorted(ds.episode_lengths.tolist()[1:]) == [30, 400]


def test_info_describes_episodes_ranges_and_provenance(tmp_path, capsys):
    out = tmp_path / "d.zarr"
    for i in range(2):
        write_recording(tmp_path / f"r{i}.mcap", duration_s=1.0 + i)
    assert cli("ingest", tmp_path / "r0.mcap", tmp_path / "r1.mcap", "--out", out) == 0
    capsys.readouterr()
    assert cli("info", out, "--json") == 0
    d = json.loads(capsys.readouterr().out)
    assert d["n_episodes"] == 2 and [e["steps"] for e in d["episodes"]] == [10, 20] and d["n_steps"] == 30
    ds = open_dataset(out)
    wrench = np.asarray(ds.arrays["wrench_world"][:])
    np.testing.assert_allclose(d["keys"]["wrench_world"]["min"], wrench.min(axis=0), rtol=1e-6)
    assert d["keys"]["camera0_rgb"]["shape"] == [30, 24, 32, 3] and "min" not in d["keys"]["camera0_rgb"]
    assert d["episodes"][1]["rates_hz"]["wrench"] == 500.0 and d["episodes"][1]["sync_report"]["grid"]["rows"] == 20
    assert cli("info", out) == 0
    text = capsys.readouterr().out
    assert "2 episodes, 30 steps (3.0 s at 10 Hz)" in text and "r1.mcap" in text and "wrench: /ft_sensor/wrench" in text
    assert cli("info", tmp_path) == 2


# --------------------------------------------------------------------------------------------
# Recordings made by other people (skipped where the shared folder is absent)


def test_real_recordings_ingest_or_say_what_is_missing(tmp_path, real_recordings, capsys):
    r = real_recordings
    ok = {
        "tera_iiwa_forearm_r2.bag": ["--no-camera"],
        "pnpush_St_block_Test_st_1.bag": ["--no-camera", "--wrench-topic", "/netft_data", "--pose-topic", "/tip_pose"],
        "pnpush_Al_block_Test_metal_1.bag": [
            "--no-camera",
            "--wrench-topic",
            "/forcetorque",
            "--pose-topic",
            "/tip_pose",
        ],
        "dlo_fr3_calib_1309.bag": [],
        # Pose only through /tf: the chain map -> base_link -> link_1 ... -> link_ft is composed.
        "pnpush_ft_test.bag": ["--no-camera", "--pose-topic", "/tf", "--pose-child-frame", "link_ft"],
    }
    for name, flags in ok.items():
        out = tmp_path / f"{name}.zarr"
        assert cli("ingest", r / name, "--out", out, "--no-progress", *flags) == 0, capsys.readouterr().err
        ds = open_dataset(out)
        ep = ds.episode(0)
        assert np.all(np.isfinite(ep["wrench_world"])) and np.all(np.diff(ep["timestamp"]) > 0)
        np.testing.assert_allclose(np.linalg.norm(ep["tcp_quat"], axis=1), 1.0, atol=1e-5)
    ft = open_dataset(tmp_path / "pnpush_ft_test.bag.zarr").episode(0)
    np.testing.assert_allclose(ft["tcp_pos"][0], [0.302, 0.0, 0.511], atol=2e-3)  # link_ft in map, not in link_6
    tera = open_dataset(tmp_path / "tera_iiwa_forearm_r2.bag.zarr")
    assert tera.n_steps > 700 and tera.episode_info(0)["sync_report"]["streams"]["wrench"]["reordered"] > 2500
    assert "put back in stamp order" in capsys.readouterr().err
    refused = {
        "tera_iiwa_2023-05-04-15-04-21.bag": (["--no-camera"], "no pose stream"),
        "tiago_force_sensor.bag": (["--no-camera"], "no pose stream"),
        "pnpush_St_block_Test_st_1.bag": (["--no-camera"], "2 wrench topics: /forcetorque, /netft_data"),
        "format_fixtures/lbx_franka_teach_json_mock.mcap": ([], "unsupported message encoding"),
        "format_fixtures/test_bag_sqlite3": (
            ["--no-camera", "--pose-topic", "/test/geometry_msgs/pose_stamped"],
            "too short",
        ),
    }
    for name, (flags, expected) in refused.items():
        assert cli("ingest", r / name, "--out", tmp_path / "x.zarr", "--no-progress", *flags) == 2, name
        err = capsys.readouterr().err
        assert expected in err and err.count("\n") == 1, (name, err)
    assert not (tmp_path / "x.zarr").exists()
