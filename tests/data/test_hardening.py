"""Reproductions of hostile input to the ingest: damaged and partial recordings, absurd values, an
outlier stamp, file-system surprises, leftovers of interrupted batches, sources edited in place."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from dataset_snapshot import snapshot
from recording_factory import T0_NS, write_recording

from irdp_data.cli_runner import run_cli
from irdp_data.errors import PartialRecordingError
from irdp_data.ingest.feed import MAX_FORCE_N, MAX_POSITION_M
from irdp_data.readers import open_recording
from irdp_data.store import open_dataset
from irdp_data.writers import RecordingWriter

SEC = 1_000_000_000
_SMALL = {"duration_s": 1.5, "camera_hz": 10.0, "wrench_hz": 200.0, "pose_hz": 50.0, "image_wh": (16, 12)}


def cli(*argv: object) -> int:
    subs = {"ingest": "irdp_data.ingest.cli", "info": "irdp_data.info", "inspect": "irdp_data.inspect"}
    return run_cli("irdp-data", "test", subs, [*map(str, argv)])


def _error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _damage_mcap_chunk(src: Path, dst: Path) -> None:
    """Overwrite the middle of the file (inside a compressed chunk) with 0xff bytes."""
    data = bytearray(src.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 64] = b"\xff" * 64
    dst.write_bytes(bytes(data))


def test_a_reader_library_failure_is_one_line_and_skip_bad_carries_on(tmp_path, capsys):
    good, other = tmp_path / "good.mcap", tmp_path / "other.bag"
    write_recording(good, **_SMALL)
    write_recording(other, "ros1", **_SMALL)
    bad = tmp_path / "bad.mcap"
    _damage_mcap_chunk(good, bad)
    out = tmp_path / "d.zarr"
    assert cli("ingest", good, "--out", out, "--no-progress") == 0
    before = snapshot(out)
    capsys.readouterr()
    assert cli("ingest", bad, "--out", out, "--no-progress") == 2
    line = _error_line(capsys.readouterr().err)
    assert str(bad) in line and "damaged recording" in line
    assert snapshot(out) == before
    assert cli("ingest", bad, other, "--out", out, "--no-progress", "--skip-bad") == 1
    text = capsys.readouterr()
    assert "1 ingested" in text.out and "1 failed" in text.out and "Traceback" not in text.err
    assert open_dataset(out).n_episodes == 2


def _zero_block_losing_messages(bag: Path) -> Path:
    """A copy of the bag whose MCAP has one zeroed 4 KiB block that loses messages silently (to
    the library: no exception), found by trying the blocks in order."""
    (inner,) = bag.glob("*.mcap")
    data = inner.read_bytes()
    for block in range(len(data) // 8192, len(data) // 4096):  # from the middle: enough is left to salvage
        bad = bag.parent / f"{bag.name}-zero{block}"
        shutil.copytree(bag, bad)
        (bad / inner.name).write_bytes(data[: block * 4096] + bytes(4096) + data[(block + 1) * 4096 :])
        try:
            with open_recording(bad) as rec:
                for _ in rec.messages([t.name for t in rec.topics]):  # decoded: a hole, not garbled messages
                    pass
        except PartialRecordingError:
            return bad
        except Exception:  # noqa: BLE001  (refused for another reason: try the next block)
            pass
        shutil.rmtree(bad)
    raise AssertionError("no zeroed block loses messages silently")


def test_a_hole_in_a_ros2_bag_is_refused_or_salvaged_with_provenance(tmp_path, capsys):
    bag = tmp_path / "bag"
    write_recording(bag, "ros2", "mcap", **{**_SMALL, "duration_s": 3.0})
    bad = _zero_block_losing_messages(bag)
    out = tmp_path / "d.zarr"
    capsys.readouterr()
    assert cli("ingest", bad, "--out", out, "--no-progress") == 2
    line = _error_line(capsys.readouterr().err)
    assert (
        "partial recording" in line and "the index lists" in line and "ends at log time" in line and "--salvage" in line
    )
    assert not out.exists()
    assert cli("ingest", bad, "--out", out, "--no-progress", "--salvage") == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "salvaged" in err
    prov = open_dataset(out).episode_info(0)
    assert prov["salvaged"] is True and "the index lists" in prov["lost"][0]
    assert cli("info", out) == 0
    assert "salvaged: topic" in capsys.readouterr().out


def _long_force_only(path: Path, seconds: float) -> None:
    """Wrench and pose at 100 Hz plus an incompressible 8 KiB 'image' topic (not ingested with
    --no-camera) at 100 Hz, so the MCAP has several 1 MiB chunks and a cut keeps the first ones."""
    noise = np.random.default_rng(0).integers(0, 256, 8192 * 16, dtype=np.uint8).tobytes()
    with RecordingWriter(path) as w:
        for i in range(int(seconds * 100)):
            t = T0_NS + i * 10_000_000
            w.write_wrench("/ft", t, t, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0], frame_id="tcp")
            w.write_pose("/pose", t, t + 1000, [0.4, 0.0, 0.2 + 0.001 * i], [0.0, 0.0, 0.0, 1.0])
            w.write_compressed_image("/noise", t, t + 2000, noise[(i % 16) * 8192 : (i % 16 + 1) * 8192])


def test_a_truncated_mcap_is_refused_by_default_and_salvaged_on_request(tmp_path, capsys):
    full = tmp_path / "full.mcap"
    _long_force_only(full, 4.0)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.7)])
    out = tmp_path / "d.zarr"
    capsys.readouterr()
    assert cli("ingest", cut, "--out", out, "--no-progress", "--no-camera") == 2
    line = _error_line(capsys.readouterr().err)
    assert "truncated MCAP" in line and "the last at log time" in line and "--salvage" in line
    assert not out.exists()
    assert cli("ingest", cut, "--out", out, "--no-progress", "--no-camera", "--salvage") == 0
    assert "salvaged" in capsys.readouterr().err
    prov = open_dataset(out).episode_info(0)
    assert prov["salvaged"] is True and "truncated MCAP" in prov["lost"][0]
    assert 10 <= open_dataset(out).n_steps < 40  # what the complete chunks hold, not the 4 s recorded


def _force_only(
    path: Path, wrench_at: dict[int, list[float]] | None = None, pos_at: dict[int, list[float]] | None = None
) -> None:
    """A force-only MCAP: 1 s of 100 Hz wrench and pose, with given values at given sample indices."""
    with RecordingWriter(path) as w:
        for i in range(100):
            t = T0_NS + i * 10_000_000
            w.write_wrench("/ft", t, t, (wrench_at or {}).get(i, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]), frame_id="tcp")
            w.write_pose("/pose", t, t + 1000, (pos_at or {}).get(i, [0.4, 0.0, 0.2]), [0.0, 0.0, 0.0, 1.0])


@pytest.mark.parametrize(
    "what, wrench_at, pos_at, expected",
    [
        ("wrench 1e39", {50: [0, 0, 1e39, 0, 0, 0]}, None, f"beyond {MAX_FORCE_N:g} N"),
        ("absurd force", {50: [2e5, 0, 0, 0, 0, 0]}, None, f"beyond {MAX_FORCE_N:g} N"),
        ("position 1e39", None, {50: [1e39, 0, 0]}, f"position beyond {MAX_POSITION_M:g} m"),
    ],
)
def test_values_beyond_float32_or_physics_are_refused(tmp_path, capsys, what, wrench_at, pos_at, expected):
    rec = tmp_path / "rec.mcap"
    _force_only(rec, wrench_at, pos_at)
    capsys.readouterr()
    assert cli("ingest", rec, "--out", tmp_path / "d.zarr", "--no-camera", "--no-progress") == 2, what
    line = _error_line(capsys.readouterr().err)
    assert expected in line and "t=1700000000.500000s" in line, line


def test_a_lone_outlier_stamp_is_dropped_and_the_rest_equals_the_clean_ingest(tmp_path, capsys):
    clean, bad = tmp_path / "clean.mcap", tmp_path / "outlier.mcap"
    write_recording(clean, duration_s=3.0)
    write_recording(bad, duration_s=3.0, wrench_fault="outlier")
    assert cli("ingest", clean, "--out", tmp_path / "a.zarr", "--no-progress") == 0
    capsys.readouterr()
    assert cli("ingest", bad, "--out", tmp_path / "b.zarr", "--no-progress") == 0
    assert "1 lone header stamp(s) far ahead" in capsys.readouterr().err
    a, b = open_dataset(tmp_path / "a.zarr").episode(0), open_dataset(tmp_path / "b.zarr").episode(0)
    st = open_dataset(tmp_path / "b.zarr").episode_info(0)["sync_report"]["streams"]["wrench"]
    assert st["outliers_dropped"] == 1 and st["reordered"] == 0 and st["duplicates_dropped"] == 0
    assert np.array_equal(a["timestamp"], b["timestamp"])
    # the sample whose stamp was corrupt is missing: only grid rows within one wrench period of it may differ
    t_lost = (st["first_outlier_ns"] - 2 * SEC) / SEC
    near = np.abs(a["timestamp"] - t_lost) < 1 / 500
    for key in ("wrench_tcp", "wrench_world", "tcp_pos", "camera0_rgb"):
        assert np.array_equal(a[key][~near], b[key][~near]), key
    assert np.max(np.abs(a["wrench_world"] - b["wrench_world"])) < 0.05  # was 7 N off before the fix


def test_out_naming_a_file_is_one_line(tmp_path, capsys):
    rec = tmp_path / "rec.mcap"
    write_recording(rec, **_SMALL)
    (tmp_path / "file").write_text("not a dataset")
    capsys.readouterr()
    assert cli("ingest", rec, "--out", tmp_path / "file", "--no-progress") == 2
    assert "is not a folder" in _error_line(capsys.readouterr().err)
    assert cli("ingest", rec, "--out", tmp_path / "file" / "d.zarr", "--no-progress") == 2
    assert "not a folder" in _error_line(capsys.readouterr().err)


def test_inspect_into_a_closed_pipe_is_quiet(tmp_path):
    rec = tmp_path / "rec.mcap"
    write_recording(rec, **_SMALL)
    cmd = f"{sys.executable} -m irdp_data.cli inspect {rec} | head -c 10 > /dev/null"
    done = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], capture_output=True, text=True, timeout=120)
    assert "Traceback" not in done.stderr and "BrokenPipe" not in done.stderr, done.stderr


def test_a_source_edited_in_place_is_announced(tmp_path, capsys):
    rec, out = tmp_path / "rec.mcap", tmp_path / "d.zarr"
    write_recording(rec, **_SMALL)
    assert cli("ingest", rec, "--out", out, "--no-progress") == 0
    rec.unlink()
    write_recording(rec, **{**_SMALL, "duration_s": 1.2})  # same path, new content
    capsys.readouterr()
    assert cli("ingest", rec, "--out", out, "--no-progress") == 0
    assert "the source changed since episode 0 was ingested from it" in capsys.readouterr().err
    assert "source changed" in " ".join(open_dataset(out).episode_info(1)["warnings"])
    rec.unlink()
    write_recording(rec, **{**_SMALL, "duration_s": 1.3})  # and again, through --jobs workers
    assert cli("ingest", rec, "--out", out, "--no-progress", "--jobs", "2") == 0
    assert "the source changed since episode 0 was ingested from it" in capsys.readouterr().err


def test_leftovers_of_an_interrupted_parallel_ingest_are_removed(tmp_path):
    rec, out = tmp_path / "rec.mcap", tmp_path / "d.zarr"
    write_recording(rec, **_SMALL)
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = int(gone.stdout)
    leftovers = [
        f".d.zarr.stage-{dead}-0badf00d",
        f"..d.zarr.stage-{dead}-0badf00d.tmp-1234abcd",
        f"..d.zarr.stage-{dead}-0badf00d.lock",
        f"..d.zarr.stage-{dead}-feedbeef.tmp-5678abcd",
        ".d.zarr.tmp-99999999",
    ]
    running = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    live = f".d.zarr.stage-{running.pid}-c0ffee00"  # the stage of an ingest still running
    for name in [*leftovers, live]:
        if name.endswith(".lock"):
            (tmp_path / name).write_text("")
        else:
            (tmp_path / name).mkdir()
            (tmp_path / name / "zarr.json").write_text(json.dumps({"ten": "MB of frames"}))
    try:
        assert cli("ingest", rec, "--out", out, "--no-progress", "--jobs", "2") == 0
    finally:
        running.kill()
        running.wait()
    names = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("."))
    assert names == [".d.zarr.lock", live]
