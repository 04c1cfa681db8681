"""Hostile and broken checkpoints, and training that is interrupted."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from safetensors.torch import load_file
from synthetic import train_argv

from irdp_data.config import load_config
from irdp_data.errors import CheckpointError, ConfigError
from irdp_model.checkpoint import safetensors_header
from irdp_model.config import RunConfig
from irdp_model.normalizer import Normalizer
from irdp_model.policy import Policy, build_model
from irdp_model.windows import action_dim, proprio_dim


@pytest.fixture()
def ckpt(tmp_path: Path, tiny_overrides: dict) -> Path:
    cfg = load_config(RunConfig, None, tiny_overrides)
    w = cfg.window
    stats = {
        "proprio": (np.zeros(proprio_dim(w)), np.ones(proprio_dim(w))),
        "wrench": (np.zeros(6), np.ones(6)),
        "action": (np.zeros((w.horizon, action_dim(w))), np.ones((w.horizon, action_dim(w)))),
    }
    folder = tmp_path / "ckpt" / "last"
    folder.mkdir(parents=True)
    Policy(cfg, build_model(cfg), Normalizer(stats)).save(folder)
    Policy.load(folder)  # the intact one loads
    return folder


def _copy(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for f in src.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    return dst


def _edit_config(folder: Path, **sections: dict) -> None:
    meta = json.loads((folder / "config.json").read_text())
    for section, values in sections.items():
        meta["config"][section].update(values)
    (folder / "config.json").write_text(json.dumps(meta))


def _refused(folder: Path, match: str) -> str:
    with pytest.raises((CheckpointError, ConfigError), match=match) as err:
        Policy.load(folder)
    assert "\n" not in str(err.value)
    return str(err.value)


@pytest.mark.parametrize(
    "section, values",
    [("model", {"n_layers": 1_000_000_000}), ("model", {"d_model": 1_000_000}), ("window", {"horizon": 1_000_000_000})],
)
def test_hostile_configs_are_refused_before_building(ckpt, tmp_path, section, values):
    bad = _copy(ckpt, tmp_path / "bad")
    _edit_config(bad, **{section: values})
    key = f"{section}.{next(iter(values))}"
    msg = _refused(bad, "does not match the weights")
    assert key in msg and str(bad / "model.safetensors") in msg


def test_a_config_of_other_shapes_is_refused(ckpt, tmp_path):
    bad = _copy(ckpt, tmp_path / "bad")
    _edit_config(bad, model={"n_layers": 1})  # cheap to build, but the weights hold two layers
    _refused(bad, "config does not match the weights: .* unexpected")


def test_broken_config_json(ckpt, tmp_path):
    bad = _copy(ckpt, tmp_path / "bad")
    (bad / "config.json").write_text("{not json")
    _refused(bad, "config.json: not valid JSON")
    (bad / "config.json").write_text("{}")
    _refused(bad, "expected an object with a 'config' object")
    (bad / "config.json").write_text('{"format": 1, "config": {}}')  # the default model: not these weights
    _refused(bad, "does not match the weights")


def _edit_meta(folder: Path, edit) -> None:
    meta = json.loads((folder / "config.json").read_text())
    edit(meta)
    (folder / "config.json").write_text(json.dumps(meta))


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda m: m.update(step="five"), "step: expected int, got 'five'"),
        (lambda m: m.update(step=-3), "step: expected >= 0, got -3"),
        (lambda m: m.update(format=99), "format: expected 1, got 99"),
        (lambda m: m.update(format=True), "format: expected int, got True"),
        (lambda m: m.pop("format"), "format: expected 1, got None"),
        (lambda m: m.update(steps=5), "unknown field 'steps'"),
        (lambda m: m.update(versions={"torch": 2}), "versions: expected package -> version strings"),
        (lambda m: m.update(ingest_config={"image_size": "big"}), "ingest_config: "),
        (lambda m: m["config"]["window"].update(image_hw=[1e6, 1e6]), "config: WindowConfig.image_hw: expected int"),
        (lambda m: m["config"]["window"].update(image_hw=[10**6, 10**6]), "config.window.image_hw: expected sides"),
        (lambda m: m["config"]["diffusion"].update(train_steps=10**9), "config.diffusion.train_steps: expected <="),
        (lambda m: m["config"].update(variant="bogus"), "config: variant: expected one of"),
        (lambda m: m["config"].update(architecture="bogus"), "config: RunConfig.architecture: expected one of"),
    ],
)
def test_every_config_json_field_is_checked(ckpt, tmp_path, edit, field):
    bad = _copy(ckpt, tmp_path / "bad")
    _edit_meta(bad, edit)
    with pytest.raises(CheckpointError) as err:
        Policy.load(bad)
    assert str(err.value).startswith(f"{bad / 'config.json'}: ") and field in str(err.value)
    assert "\n" not in str(err.value)


def test_weights_holding_nan_or_inf_are_refused(ckpt, tmp_path):
    from safetensors.torch import save_file

    bad = _copy(ckpt, tmp_path / "bad")
    tensors = load_file(str(bad / "model.safetensors"))
    name = sorted(k for k, t in tensors.items() if t.is_floating_point())[0]
    for value in (float("nan"), float("inf")):
        tensors[name].view(-1)[-1] = value
        save_file(tensors, str(bad / "model.safetensors"))
        _refused(bad, f"model.safetensors: weight {name} holds 1 NaN or inf value")


def test_serve_and_eval_print_one_line_for_a_bad_checkpoint_field(ckpt, tmp_path, capfd):
    from irdp_model.serve import main as serve_main
    from pipelines.evaluate import main as eval_main

    bad = _copy(ckpt, tmp_path / "bad")
    _edit_meta(bad, lambda m: m.update(step="five"))
    eval_args = ["--checkpoint", str(bad), "--task", "box_flip", "--trials", "1", "--out", str(tmp_path / "e")]
    for main, argv in ((serve_main, ["--checkpoint", str(bad), "--port", "0"]), (eval_main, eval_args)):
        assert main(argv) == 2
        err = capfd.readouterr().err
        assert err == f"error: {bad / 'config.json'}: step: expected int, got 'five'\n", err


def test_truncated_or_corrupt_safetensors(ckpt, tmp_path):
    bad = _copy(ckpt, tmp_path / "bad")
    weights = (ckpt / "model.safetensors").read_bytes()
    for data, match in [
        (weights[:4], "truncated safetensors"),
        (weights[: len(weights) // 2], "truncated or corrupt safetensors"),
        ((2**40).to_bytes(8, "little") + weights[8:], "corrupt safetensors file"),
        (weights[:8] + b"#" + weights[9:], "corrupt safetensors header"),
    ]:
        (bad / "model.safetensors").write_bytes(data)
        _refused(bad, match)


def test_broken_normaliser(ckpt, tmp_path):
    bad = _copy(ckpt, tmp_path / "bad")
    for text in (
        '{"proprio": {"min": [0, 1]}}',
        '{"proprio": {"min": [0, 1], "max": [0]}}',
        "[1, 2]",
        '{"wrench": {"min": ["a"], "max": [1]}}',
    ):
        (bad / "normalizer.json").write_text(text)
        _refused(bad, "normalizer.json: broken normaliser")


def test_safetensors_header_matches_the_tensors(ckpt):
    header = safetensors_header(ckpt / "model.safetensors")
    tensors = load_file(str(ckpt / "model.safetensors"))
    assert {k: v[1] for k, v in header.items()} == {k: tuple(t.shape) for k, t in tensors.items()}


# -- interrupted training ------------------------------------------------------------------------


def _train_cmd(data: Path, out: Path, tiny: dict, *extra: str) -> list[str]:
    return [sys.executable, "-m", "irdp_model.train", *train_argv(data, out, tiny, *extra)]


def _steps(run: Path) -> list[int]:
    if not (run / "metrics.jsonl").exists():
        return []
    return [r["step"] for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if "loss" in r]


def _wait_for(cond, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    t0 = time.monotonic()
    while not cond():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout_s, "training did not get there in time"
        time.sleep(0.2)


@pytest.mark.slow
def test_periodic_save_survives_kill_9(tiny_dataset, tiny_overrides, tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path.cwd()), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(
        _train_cmd(tiny_dataset, run, tiny_overrides, "--max-steps", "100000", "--save-every-min", "0.001"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        _wait_for(lambda: (run / "last" / "config.json").is_file(), proc)
    finally:
        proc.kill()
        proc.wait()
    assert json.loads((run / "last" / "config.json").read_text())["step"] >= 1
    Policy.load(run / "last")
