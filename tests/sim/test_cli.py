"""`irdp-sim tasks` and `irdp-sim record` as a user runs them."""

import json

from pipelines.sim.cli import main
from pipelines.sim.tasks import TASK_NAMES


def test_tasks_lists_every_task_with_rules(capsys):
    assert main(["tasks"]) == 0
    out = capsys.readouterr().out
    for name in TASK_NAMES:
        assert f"{name}:" in out
    assert out.count("success:") == 3 and "14 N" in out


def test_record_writes_files_and_summary(tmp_path, capsys):
    out = tmp_path / "demos"
    rc = main(
        [
            "record",
            "--task",
            "hole_insert",
            "--episodes",
            "2",
            "--out",
            str(out),
            "--image-size",
            "32x32",
            "--seed",
            "5",
        ]
    )
    assert rc == 0
    assert sorted(p.name for p in out.glob("*.mcap")) == ["hole_insert_00005.mcap", "hole_insert_00006.mcap"]
    summary = json.loads((out / "summary.json").read_text())
    assert [s["seed"] for s in summary] == [5, 6] and all(s["success"] for s in summary)
    # Existing files are not silently replaced.
    rc = main(["record", "--task", "hole_insert", "--episodes", "1", "--out", str(out), "--seed", "5"])
    assert rc == 2 and "exists already" in capsys.readouterr().err


def test_bad_arguments_are_one_line_errors(tmp_path, capsys):
    assert main(["record", "--task", "nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown task 'nope'" in err
    assert main(["record", "--task", "box_flip", "--out", str(tmp_path), "--image-size", "big"]) == 2
    assert "expected WIDTHxHEIGHT" in capsys.readouterr().err


def test_record_takes_a_config_file_and_set_overrides(tmp_path, capsys):
    cfg = tmp_path / "record.yaml"
    cfg.write_text(f"task: hole_insert\nepisodes: 1\nout: {tmp_path / 'demos'}\nimage_size: 32x32\nseed: 3\n")
    assert main(["record", "--config", str(cfg), "--set", "seed=7"]) == 0
    assert [p.name for p in (tmp_path / "demos").glob("*.mcap")] == ["hole_insert_00007.mcap"]
    capsys.readouterr()
    assert main(["record", "--task", "box_flip"]) == 2  # the output folder is required, from a flag or the file
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out: required" in err
    assert main(["record", "--config", str(cfg), "--set", "episode=2"]) == 2
    assert "RecordConfig: unknown keys ['episode']" in capsys.readouterr().err
