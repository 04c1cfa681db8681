"""irdp-eval, irdp-serve and irdp-probe take their settings from their dataclasses: --help without torch, one
default per setting (InferenceConfig's, shared by both), --config FILE -> --set -> flags."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from irdp_data.config import config_from_args
from irdp_model.inference_config import InferenceConfig

_LOADED = """
import contextlib, io, json, sys
with contextlib.redirect_stdout(io.StringIO()) as out:
    try:
        {code}
    except SystemExit:
        pass
print(json.dumps({{"help": out.getvalue(), "loaded": sorted(sys.modules)}}))
"""


def _run(code: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", _LOADED.format(code=code)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ},
        check=True,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_inference_config_and_the_tools_help_load_no_torch() -> None:
    found = _run("import irdp_model.inference_config")
    assert "irdp_model.inference_config" in found["loaded"] and "torch" not in found["loaded"]
    d = InferenceConfig()
    for code in (
        "from pipelines.evaluate import main; main(['--help'])",
        "from irdp_model.serve import main; main(['--help'])",
    ):
        found = _run(code)
        assert [m for m in found["loaded"] if m.split(".")[0] == "torch"] == [], code
        text = " ".join(found["help"].split())
        # the defaults shown are InferenceConfig's own
        assert "--exec-horizon EXEC_HORIZON h_e: control steps per chunk" in text
        assert (
            f"(default: {d.exec_horizon})" in text
            and "--latency LATENCY" in text
            and "--fast-path {none,int8,fp16,int4}" in text
        )
        assert "--config FILE" in text and "--set KEY=VALUE" in text
    found = _run("from pipelines.probe import main; main(['--help'])")
    assert [m for m in found["loaded"] if m.split(".")[0] == "torch"] == []
    assert "--delta-n DELTA_N newtons added along the contact normal" in " ".join(found["help"].split())
    found = _run("from irdp_model.train import main; main(['--help'])")
    assert [m for m in found["loaded"] if m.split(".")[0] == "torch"] == []
    assert "--max-steps MAX_STEPS optimiser steps in the whole run (default: the preset's)" in " ".join(
        found["help"].split()
    )
    assert _run("import irdp_model.inference; print(1)")["loaded"].count("torch") == 1  # the check sees torch


def test_eval_settings_resolve_file_then_set_then_flags(tmp_path: Path, capsys) -> None:
    from pipelines.evaluate import EvalConfig, build_parser, main

    f = tmp_path / "eval.yaml"
    f.write_text("task: switch_toggle\ntrials: 4\ninference:\n  exec_horizon: 4\n  latency_steps: 2\n")
    args = build_parser().parse_args(
        [
            "--out",
            "o",
            "--config",
            str(f),
            "--set",
            "inference.latency_steps=0",
            "--trials",
            "3",
            "--camera-size",
            "64x48",
        ]
    )
    cfg = config_from_args(EvalConfig, args)
    assert (cfg.task, cfg.trials, cfg.camera_size, cfg.plots) == ("switch_toggle", 3, (64, 48), True)
    assert cfg.inference == InferenceConfig(exec_horizon=4, latency_steps=0)
    args = build_parser().parse_args(
        ["--out", "o", "--task", "box_flip", "--latency", "2", "--no-plots", "--mode", "receding"]
    )
    cfg = config_from_args(EvalConfig, args)
    assert cfg == EvalConfig(task="box_flip", plots=False, inference=InferenceConfig(mode="receding", latency_steps=2))
    # bad settings: one line, exit 2, before any policy is loaded
    assert main(["--out", str(tmp_path / "x"), "--checkpoint", "none", "--set", "inference.exec_horizon=0"]) == 2
    err = capsys.readouterr().err
    assert "--task: required" in err and len(err.strip().splitlines()) == 1
    assert (
        main(
            [
                "--out",
                str(tmp_path / "x"),
                "--checkpoint",
                "c",
                "--task",
                "box_flip",
                "--set",
                "inference.exec_horizon=0",
            ]
        )
        == 2
    )
    assert "inference.exec_horizon: expected >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_serve_settings_resolve_with_limits_from_file_and_flags(tmp_path: Path) -> None:
    from irdp_model.serve import SafetyConfig, ServeConfig, _workspace, build_parser

    f = tmp_path / "serve.yaml"
    f.write_text("checkpoint: runs/x/last\nport: 0\nsafety:\n  force_limit_n: 20\n  max_turn_rad: 0.5\n")
    args = build_parser().parse_args(
        ["--config", str(f), "--max-step", "0", "--seed", "3", "--workspace", "0,0,0,1,1,1"]
    )
    cfg = config_from_args(ServeConfig, args, {"safety": _workspace(args.workspace)})
    assert (cfg.checkpoint, cfg.port, cfg.host, cfg.inference) == (
        "runs/x/last",
        0,
        "127.0.0.1",
        InferenceConfig(seed=3),
    )
    assert cfg.safety == SafetyConfig(20.0, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), None, 0.5)
    args = build_parser().parse_args(["--checkpoint", "c", "--force-limit", "0"])
    assert config_from_args(ServeConfig, args).safety == SafetyConfig(force_limit_n=None)
