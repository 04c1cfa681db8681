"""Hostile configuration files: an alias bomb, deep nesting, absurd sizes, wrong shapes. Every
tool that loads a config through `irdp_data.config` answers with one line and exits non-zero."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable

import pytest
from recording_factory import write_recording

from irdp_data.cli_runner import run_cli
from irdp_data.config import MAX_VALUES, load_config, set_overrides
from irdp_data.errors import ConfigError
from irdp_data.ingest_config import IngestConfig

_BOUND_S = 90
_SMALL = {"duration_s": 1.5, "camera_hz": 10.0, "wrench_hz": 200.0, "pose_hz": 50.0, "image_wh": (16, 12)}
_TOOLS = {
    "ingest": ["irdp_data.cli", "ingest", "{rec}", "--out", "{out}", "--no-progress"],
    "train": ["irdp_model.train", "--print-config"],
    "sim": ["pipelines.sim.cli", "record", "--task", "box_flip", "--episodes", "1", "--out", "{out}"],
}


def _alias_bomb() -> str:
    """Ten levels of nine aliases each: 9**10 strings once expanded, a few hundred bytes of text."""
    levels = ['l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    levels += [f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 9)}]" for i in range(1, 10)]
    return "camera_topic: {" + ", ".join(levels) + "}\n"


def _run(tool: str, config, tmp_path) -> subprocess.CompletedProcess[str]:
    rec = tmp_path / "rec.mcap"
    if tool == "ingest" and not rec.exists():
        write_recording(rec, **_SMALL)
    argv = [a.format(rec=rec, out=tmp_path / "out") for a in _TOOLS[tool]]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run(
        [sys.executable, "-m", *argv, "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=_BOUND_S,
        env=env,
    )


def _one_line(res: subprocess.CompletedProcess[str]) -> str:
    assert res.returncode != 0 and "Traceback" not in res.stderr, res.stderr[-2000:]
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, res.stderr[-2000:]
    return lines[0]


def test_an_alias_bomb_is_refused_quickly(tmp_path):
    config = tmp_path / "bomb.yaml"
    config.write_text(_alias_bomb())
    t0 = time.perf_counter()
    line = _one_line(_run("ingest", config, tmp_path))
    assert f"expected at most {MAX_VALUES} values" in line and time.perf_counter() - t0 < 30
    with pytest.raises(ConfigError, match="YAML aliases"):
        set_overrides([f"camera_topic={_alias_bomb().split(': ', 1)[1]}"])


def _main(tool: str) -> Callable[[list[str]], int]:
    if tool == "train":
        from irdp_model.train import main
    elif tool == "sim":
        from pipelines.sim.cli import main
    else:
        from irdp_data.cli import main
    return main


# Deeper than any parser can recurse: at least one Python frame per level. (Deeper costs more time
# in PyYAML's scanner, which looks ahead over the whole flow, and shows nothing more.)
TOO_DEEP = sys.getrecursionlimit()


@pytest.mark.parametrize("tool", ["ingest", "train", "sim"])
def test_deep_nesting_is_one_line_in_every_tool(tmp_path, capsys, tool):
    config = tmp_path / "deep.yaml"
    config.write_text("task: " + "[" * TOO_DEEP + "]" * TOO_DEEP + "\n")
    argv = [a.format(rec=tmp_path / "rec.mcap", out=tmp_path / "out") for a in _TOOLS[tool][1:]]
    assert _main(tool)([*argv, "--config", str(config)]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "nested too deeply" in lines[0] and "Traceback" not in err, err


def test_deep_toml_and_moderately_deep_yaml_are_refused(tmp_path):
    toml = tmp_path / "deep.toml"
    toml.write_text("camera_topic = " + "[" * TOO_DEEP + "]" * TOO_DEEP + "\n")
    with pytest.raises(ConfigError, match="nested too deeply"):
        load_config(IngestConfig, toml)
    yaml = tmp_path / "deep.yaml"
    yaml.write_text("camera_topic: " + "[" * 200 + "]" * 200 + "\n")  # parses; deeper than any config
    with pytest.raises(ConfigError, match="levels of nesting"):
        load_config(IngestConfig, yaml)
    with pytest.raises(ConfigError, match="nested too deeply"):
        set_overrides(["camera_topic=" + "[" * TOO_DEEP + "]" * TOO_DEEP])


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("image_size: [100000, 100000]\n", "image_size: expected (width, height) of 1..4096 pixels each"),
        ("image_size: [64, 48, 3]\n", "IngestConfig.image_size: expected tuple[int, int] | None, got [64, 48, 3]"),
        ("max_gap_s: .inf\n", "IngestConfig.max_gap_s: expected a finite number, got inf"),
        ("camera_topic: [" + "7, " * 20_000 + "]\n", "IngestConfig.camera_topic: expected str | None, got [7, 7"),
    ],
)
def test_every_field_is_validated_with_a_short_line(tmp_path, capsys, text, expected):
    config = tmp_path / "c.yaml"
    config.write_text(text)
    rec = tmp_path / "rec.mcap"
    write_recording(rec, **_SMALL)
    subs = {"ingest": "irdp_data.ingest.cli"}
    assert (
        run_cli("irdp-data", "test", subs, ["ingest", str(rec), "--out", str(tmp_path / "d"), "--config", str(config)])
        == 2
    )
    err = capsys.readouterr().err
    line = next(ln for ln in err.splitlines() if ln.startswith("error:"))
    assert expected in line and len(line) < 300 and "Traceback" not in err, err
    assert not (tmp_path / "d").exists()


def test_a_fifo_given_as_config_is_refused_without_reading_it(tmp_path):
    fifo = tmp_path / "c.yaml"
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match="expected a config file, got a FIFO"):
        load_config(IngestConfig, fifo)
    with pytest.raises(ConfigError, match="got a folder"):
        load_config(IngestConfig, tmp_path)
