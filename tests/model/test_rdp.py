"""The RDP baseline's network and two-stage training (irdp_model/rdp.py, rdp_train.py) on tiny data."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from synthetic import train_argv

from irdp_data.errors import ConfigError
from irdp_model.checkpoint import find_checkpoint
from irdp_model.normalizer import Normalizer
from irdp_model.policies import RDPPolicy
from irdp_model.policy import Policy
from irdp_model.rdp import AsymmetricTokenizer, RDPConfig
from irdp_model.rdp_train import tokenizer_errors
from irdp_model.train import main
from irdp_model.windows import WindowDataset, split_episodes


def _args(data: Path, out: Path, tiny: dict, *extra: str) -> list[str]:
    return train_argv(data, out, tiny, "--variant", "rdp", *extra)


def _rows(run: Path) -> list[dict]:
    return [json.loads(r) for r in (run / "metrics.jsonl").read_text().splitlines()]


def test_tokenizer_decoder_is_causal_in_the_force() -> None:
    torch.manual_seed(0)
    at = AsymmetricTokenizer(RDPConfig(hidden=32), action_dim=6, horizon=16).eval()
    latent, wrench = torch.randn(2, 4, 4), torch.randn(2, 16, 6)
    with torch.no_grad():
        full = at.decode(latent, wrench)
        for s in (0, 5, 15):
            changed = wrench.clone()
            changed[:, s:] += 3.0 * torch.randn(2, 16 - s, 6)  # change the force from row s on
            other = at.decode(latent, changed)
            assert torch.equal(other[:, :s], full[:, :s])  # earlier decoded actions: bit-identical
            assert (other[:, s] - full[:, s]).abs().max() > 1e-4  # row s does use its force
            # a prefix decode (what the fast loop runs) is the one-shot decode's first rows
            assert torch.equal(at.decode(latent, wrench[:, : s + 1]), full[:, : s + 1])
        assert not torch.equal(at.decode(latent + 0.5, wrench), full)  # and the latent matters


def test_rdp_trains_both_stages_reports_the_tokenizer_error_and_loads(tiny_dataset, tiny_overrides, tmp_path) -> None:
    tiny_overrides["train"].update({"val_every": 20, "lr": 1e-3})
    tiny_overrides["rdp"] = {"at_steps": 40, "hidden": 32, "at_batch_size": 32, "at_lr": 3e-3}
    run = tmp_path / "run"
    assert main(_args(tiny_dataset, run, tiny_overrides, "--max-steps", "3")) == 0
    rows = _rows(run)
    at_val = [r for r in rows if r["stage"] == "at" and "at_val_pos_err_mm" in r]
    assert [r["step"] for r in at_val] == [20, 40]
    assert any(r["stage"] == "ldp" and "val_pos_err_mm" in r for r in rows)
    assert len([r for r in rows if r["stage"] == "ldp" and "loss" in r]) == 3
    # the reported held-out reconstruction error is the trained tokenizer's, far below an untrained one's
    policy = Policy.load(run / "last")
    assert isinstance(policy, RDPPolicy) and policy.step == 3 and "latent" in policy.normalizer.stats
    w = policy.config.window
    _, val_eps = split_episodes(4, w.val_fraction, 0)
    val = WindowDataset(tiny_dataset, w, val_eps, augment=False)
    trained = tokenizer_errors(policy.model.at, policy.normalizer, val)
    assert trained["at_val_pos_err_mm"] == pytest.approx(at_val[-1]["at_val_pos_err_mm"], rel=1e-5)
    torch.manual_seed(1)
    untrained = tokenizer_errors(AsymmetricTokenizer(policy.config.rdp, 6, w.horizon), policy.normalizer, val)
    assert trained["at_val_pos_err_mm"] < 0.6 * untrained["at_val_pos_err_mm"]
    # stage 2 kept the stage-1 tokenizer (frozen), in the same safetensors checkpoint as the LDP
    tok = load_file(str(run / "at" / "last" / "tokenizer.safetensors"))
    weights = load_file(str(run / "last" / "model.safetensors"))
    assert all(torch.equal(weights[f"at.{k}"], v) for k, v in tok.items())
    ep = __import__("irdp_data.store", fromlist=["open_dataset"]).open_dataset(tiny_dataset).episode(0)
    obs = {
        "images": ep["camera0_rgb"][8:10],
        "tcp_pos": ep["tcp_pos"][8:10],
        "tcp_quat": ep["tcp_quat"][8:10],
        "wrench": ep["wrench_tcp"][8:10],
    }
    chunk = policy.predict_chunk(obs, torch.Generator().manual_seed(0))
    assert chunk.pos_m.shape == (16, 3) and np.abs(chunk.pos_m - ep["tcp_pos"][9]).max() < 0.2
    # a second run into the same folder needs --resume; the latent must fit the horizon
    assert main(_args(tiny_dataset, run, tiny_overrides, "--max-steps", "3")) != 0
    with pytest.raises(ConfigError, match="divisor of window.horizon 16"):
        AsymmetricTokenizer(RDPConfig(latent_steps=5), 6, 16)


def test_rdp_resume_continues_bit_for_bit(tiny_dataset, tiny_overrides, tmp_path) -> None:
    tiny_overrides["train"]["ckpt_every"] = 2
    tiny_overrides["rdp"] = {"at_steps": 10, "hidden": 32, "at_batch_size": 16}
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(_args(tiny_dataset, a, tiny_overrides, "--max-steps", "4")) == 0
    b.mkdir()
    shutil.copytree(a / "at", b / "at")
    shutil.copytree(a / "step_0000002", b / "last")  # as if stage 2 had stopped after step 2
    assert main(_args(tiny_dataset, b, tiny_overrides, "--max-steps", "4", "--resume")) == 0
    sa, sb = (
        load_file(str(a / "last" / "train_state.safetensors")),
        load_file(str(b / "last" / "train_state.safetensors")),
    )
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)

    def ldp(run: Path) -> list[float]:
        return [r["loss"] for r in _rows(run) if r["stage"] == "ldp" and "loss" in r]

    assert ldp(a)[2:] == ldp(b)
    assert not any(r["stage"] == "at" and "loss" in r for r in _rows(b))  # the finished tokenizer was not retrained
    assert Normalizer.from_json(json.loads((b / "last" / "normalizer.json").read_text())).stats.keys() >= {
        "latent",
        "action",
    }


def _send_sigint_when(cond, timeout_s: float = 120.0) -> threading.Thread:
    """A real Ctrl-C (SIGINT to this process) once `cond()` holds, from a watcher thread."""

    def watch() -> None:
        t0 = time.monotonic()
        while not cond():
            if time.monotonic() - t0 > timeout_s:
                return
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGINT)

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def _at_loss_rows(run: Path) -> int:
    try:
        return sum(r.get("stage") == "at" and "loss" in r for r in _rows(run))
    except (FileNotFoundError, json.JSONDecodeError):  # not there yet, or a row half written
        return 0


def test_rdp_ctrl_c_saves_the_stage_resume_continues_and_logs_to_tensorboard(
    tiny_dataset, tiny_overrides, tmp_path, capsys
) -> None:
    """The shared loop's interrupt save, resume and TensorBoard logging, for the two-stage RDP."""
    tiny_overrides["rdp"] = {"at_steps": 100_000, "hidden": 32, "at_batch_size": 16}
    run = tmp_path / "run"
    watcher = _send_sigint_when(lambda: _at_loss_rows(run) >= 2)
    assert main(_args(tiny_dataset, run, tiny_overrides, "--max-steps", "2", "--save-every-min", "0")) == 130
    watcher.join()
    assert "interrupted at step" in capsys.readouterr().err
    at_step = json.loads((run / "at" / "last" / "config.json").read_text())["step"]
    assert 2 <= at_step < 100_000 and not (run / "last").exists()  # stage 1's checkpoint, stage 2 not begun
    # resume with the tokenizer's steps cut to where it stopped: stage 1 is finished, stage 2 trains
    tiny_overrides["rdp"]["at_steps"] = at_step
    resume = _args(tiny_dataset, run, tiny_overrides, "--max-steps", "2", "--resume")
    assert main(resume) == 0
    rows = _rows(run)
    at_rows, ldp_rows = ([r for r in rows if r["stage"] == stage and "loss" in r] for stage in ("at", "ldp"))
    # the signal lands anywhere in a step: its row may be written or not, its checkpoint is
    assert [r["step"] for r in at_rows] == list(range(1, len(at_rows) + 1)) and len(at_rows) >= at_step - 1
    assert [r["step"] for r in ldp_rows] == [1, 2]
    assert Policy.load(run / "last").step == 2
    # TensorBoard: one tag per stage and key, stage 2's steps after the tokenizer's
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run), size_guidance={"scalars": 0})
    acc.Reload()
    assert {"at/loss", "at/at_mse", "ldp/loss", "ldp/val_pos_err_mm"} <= set(acc.Tags()["scalars"])
    got_at = [(e.step, e.value) for e in acc.Scalars("at/loss")]  # (the last row's events may be cut off too)
    assert len(at_rows) - 1 <= len(got_at) <= len(at_rows) and len(got_at) >= 1
    assert got_at == [(r["step"], pytest.approx(r["loss"], rel=1e-6)) for r in at_rows[: len(got_at)]]
    assert [e.step for e in acc.Scalars("ldp/loss")] == [at_step + 1, at_step + 2]
    assert [e.value for e in acc.Scalars("ldp/loss")] == pytest.approx([r["loss"] for r in ldp_rows], rel=1e-6)
    # --resume once more: both stages are finished, and nothing is written
    capsys.readouterr()
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*")}
    assert main(resume) == 0
    assert "the run is finished (step 2 of max_steps 2)" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*")} == before


def test_rdp_periodic_save_survives_kill_9(tiny_dataset, tiny_overrides, tmp_path) -> None:
    """--save-every-min saves the tokenizer stage too: a run killed in stage 1 resumes from it."""
    tiny_overrides["rdp"] = {"at_steps": 100_000, "hidden": 32, "at_batch_size": 16}
    run = tmp_path / "run"
    args = _args(tiny_dataset, run, tiny_overrides, "--max-steps", "1", "--save-every-min", "0.0005")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path.cwd()), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "irdp_model.train", *args], env=env, stderr=subprocess.DEVNULL)
    try:
        t0 = time.monotonic()
        while find_checkpoint(run / "at" / "last") is None:  # only the periodic save writes one in stage 1
            assert proc.poll() is None and time.monotonic() - t0 < 120
            time.sleep(0.1)
    finally:
        proc.kill()
        proc.wait()
    found = find_checkpoint(run / "at" / "last")  # (the kill may land mid-write: then the moved-aside copy)
    at_step = json.loads((found / "config.json").read_text())["step"]
    assert at_step >= 1 and not (run / "last").exists()
    tiny_overrides["rdp"]["at_steps"] = at_step
    assert main(_args(tiny_dataset, run, tiny_overrides, "--max-steps", "1", "--resume")) == 0
    assert Policy.load(run / "last").step == 1
