"""The RDP baseline's network and two-stage training (irdp_model/rdp.py, rdp_train.py) on tiny data."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from synthetic import train_argv

from irdp_data.errors import ConfigError
from irdp_model.normalizer import Normalizer
from irdp_model.policy import Policy
from irdp_model.rdp import AsymmetricTokenizer, RDPConfig
from irdp_model.rdp_runner import RDPPolicy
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
