"""Folders and globs as ingest inputs; frames of another size resized to the dataset's on append."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from recording_factory import frame_index, write_recording

from irdp_data.cli import main
from irdp_data.ingest.inputs import expand_inputs
from irdp_data.store import open_dataset


def test_folder_recursive_sorted_and_notes(tmp_path: Path, capsys) -> None:
    demos = tmp_path / "demos"
    (demos / "day2").mkdir(parents=True)
    write_recording(demos / "b.mcap", duration_s=1.0, camera=None)
    write_recording(demos / "a.bag", "ros1", duration_s=1.2, camera=None)
    write_recording(demos / "day2" / "c_ros2", "ros2", duration_s=1.4, camera=None)
    (demos / "summary.json").write_text(json.dumps({"episodes": 3}))
    (demos / "a.irdp_sim.json").write_text(json.dumps({"task": "wipe"}))  # a.bag's sidecar: silently its
    (demos / "day2" / "notes.txt").write_text("k low")
    found, notes = expand_inputs([str(demos)])
    assert [Path(p).name for p in found] == ["a.bag", "b.mcap", "c_ros2"]  # sorted, bag dir not entered
    assert any("summary.json: not a recording" in n for n in notes) and any("notes.txt" in n for n in notes)
    assert not any("irdp_sim" in n for n in notes)
    out = tmp_path / "ds.zarr"
    assert main(["ingest", str(demos), "--out", str(out), "--no-camera", "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert "3 ingested" in captured.out and "summary.json: not a recording, passed over" in captured.err
    assert [Path(e["source"]).name for e in open_dataset(out).attrs["episodes"]] == ["a.bag", "b.mcap", "c_ros2"]
    # a quoted glob; already-stored sources are skipped (idempotent)
    assert main(["ingest", str(demos / "**" / "*.mcap"), "--out", str(out), "--no-camera", "--no-progress"]) == 0
    assert "0 ingested (0 steps), 1 skipped" in capsys.readouterr().out
    assert main(["ingest", str(tmp_path / "nothing*.mcap"), "--out", str(out), "--no-progress"]) == 2
    assert "no file matches" in capsys.readouterr().err


def test_append_other_resolution_is_resized(tmp_path: Path, capsys) -> None:
    small, big = tmp_path / "small.mcap", tmp_path / "big.mcap"
    write_recording(small, duration_s=1.0, image_wh=(32, 24))
    write_recording(big, duration_s=1.5, image_wh=(64, 48))
    out = tmp_path / "ds.zarr"
    assert main(["ingest", str(small), "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["ingest", str(big), "--out", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert err.count("camera frames are 64x48, resized to the dataset's 32x24") == 1
    ds = open_dataset(out)
    assert ds.n_episodes == 2 and ds.arrays["camera0_rgb"].shape[1:] == (24, 32, 3)
    frames = ds.episode(1, ["camera0_rgb"])["camera0_rgb"]
    ts = ds.episode(1, ["timestamp"])["timestamp"]
    # the flat frame colours still say which frame was picked: the newest at or before the grid time
    picked = [frame_index(f) for f in frames]
    assert np.all(np.diff(picked) >= 0) and picked[-1] > picked[0] and len(ts) == len(frames)
    assert "resized" in ds.attrs["episodes"][1]["warnings"][-1]
    # with workers (-j 2) the same rule applies
    other = tmp_path / "big2.mcap"
    write_recording(other, duration_s=1.2, image_wh=(48, 40))
    j = tmp_path / "j.zarr"
    assert main(["ingest", str(other), str(big), "--out", str(j), "--no-progress", "-j", "2"]) == 0
    assert open_dataset(j).n_episodes == 2  # whichever finished first set the size
    said = capsys.readouterr()
    assert "resized to the dataset's" in said.err  # by the copy, or by a later worker


def test_quiet_drops_the_notes_and_keeps_warnings_and_results(tmp_path: Path, capsys) -> None:
    """Notes and warnings are log lines on stderr, results are on stdout; -q keeps only the warnings."""
    demos = tmp_path / "demos"
    demos.mkdir()
    write_recording(demos / "a.mcap", duration_s=0.6, image_wh=(32, 24))
    (demos / "notes.txt").write_text("k low")
    out = tmp_path / "ds.zarr"
    assert main(["ingest", "-q", str(demos), "--out", str(out), "--no-progress"]) == 0
    said = capsys.readouterr()
    assert "1 ingested" in said.out and said.err == ""
    big = tmp_path / "big.mcap"
    write_recording(big, duration_s=0.6, image_wh=(64, 48))
    assert main(["ingest", str(big), "--out", str(out), "--no-progress", "--quiet"]) == 0
    said = capsys.readouterr()
    assert "1 ingested" in said.out and "resized" not in said.out
    assert said.err.count("\n") == 1 and "warning:" in said.err and "resized to the dataset's 32x24" in said.err
    assert main(["ingest", str(demos), "--out", str(out), "--no-progress"]) == 0  # without -q: the note too
    said = capsys.readouterr()
    assert "notes.txt: not a recording" in said.err and "notes.txt" not in said.out
