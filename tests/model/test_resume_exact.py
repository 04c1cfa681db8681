"""Ctrl-C (a real SIGINT to a real irdp-train process) and --resume give the uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from synthetic import train_argv


def _cmd(data: Path, out: Path, tiny: dict, *extra: str) -> list[str]:
    return [sys.executable, "-m", "irdp_model.train", *train_argv(data, out, tiny, *extra)]


def _losses(run: Path) -> dict[int, float]:
    rows = map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if (run / "metrics.jsonl").exists() else []
    return {r["step"]: r["loss"] for r in rows if "loss" in r}


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path.cwd()), os.environ.get("PYTHONPATH", "")])}


def _interrupt_at(cmd: list[str], run: Path, step: int, timeout_s: float = 180.0) -> None:
    """Starts `cmd` and sends SIGINT half a step after the run has logged `step` steps: inside the
    next step's loss and optimiser update, where most of a step's time goes."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=_env())
    t0, seen = time.monotonic(), {}  # logged steps -> when they were first seen
    while len(seen) < step:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout_s, "training did not get there in time"
        for s in _losses(run):
            seen.setdefault(s, time.monotonic())
        time.sleep(0.002)
    times = sorted(seen.values())[-6:]
    time.sleep(0.5 * (times[-1] - times[0]) / (len(times) - 1))
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=timeout_s)
    assert proc.returncode == 130, err
    assert "interrupted at step" in err and "Traceback" not in err, err


@pytest.mark.slow  # three short training processes
@pytest.mark.parametrize("workers", [0, 2])
def test_ctrl_c_then_resume_equals_the_uninterrupted_run(tiny_dataset, tiny_overrides, tmp_path, workers) -> None:
    tiny_overrides["model"]["dropout"] = 0.1  # dropout draws from the global RNG too
    tiny_overrides["train"].update({"workers": workers, "val_every": 25})
    straight, cut = tmp_path / "straight", tmp_path / "cut"
    done = subprocess.run(
        _cmd(tiny_dataset, straight, tiny_overrides, "--max-steps", "60"), capture_output=True, text=True, env=_env()
    )
    assert done.returncode == 0, done.stderr
    _interrupt_at(_cmd(tiny_dataset, cut, tiny_overrides, "--max-steps", "60", "--save-every-min", "0"), cut, 21)
    stopped = json.loads((cut / "last" / "config.json").read_text())["step"]
    assert 21 <= stopped < 60
    resumed = subprocess.run(
        _cmd(tiny_dataset, cut, tiny_overrides, "--max-steps", "60", "--resume"),
        capture_output=True,
        text=True,
        env=_env(),
    )
    assert resumed.returncode == 0, resumed.stderr
    a, b = _losses(straight), _losses(cut)
    assert b[30] == a[30] and all(b[s] == a[s] for s in range(stopped + 1, 61))
    sa = load_file(str(straight / "last" / "train_state.safetensors"))
    sb = load_file(str(cut / "last" / "train_state.safetensors"))
    assert sa.keys() == sb.keys() and [k for k in sa if not torch.equal(sa[k], sb[k])] == []
    # --resume on the finished run: nothing to do, nothing written
    before = {p: p.stat().st_mtime_ns for p in cut.rglob("*")}
    again = subprocess.run(
        _cmd(tiny_dataset, cut, tiny_overrides, "--max-steps", "60", "--resume"),
        capture_output=True,
        text=True,
        env=_env(),
    )
    assert again.returncode == 0 and "the run is finished" in again.stdout, again.stderr
    assert {p: p.stat().st_mtime_ns for p in cut.rglob("*")} == before
