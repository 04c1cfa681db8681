import json
import shutil
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from synthetic import train_argv

from irdp_data.config import config_to_dict, read_config_file
from irdp_data.errors import ConfigError
from irdp_model.config import VARIANTS, RunConfig, resolve_config
from irdp_model.policy import Policy, build_model
from irdp_model.presets import PRESET_DIR, preset_names, read_preset
from irdp_model.train import main
from irdp_model.train_loop import lr_factor


def _losses(run: Path) -> list[float]:
    return [r["loss"] for r in map(json.loads, (run / "metrics.jsonl").read_text().splitlines()) if "loss" in r]


def test_loss_falls_on_a_tiny_dataset(tiny_dataset, tiny_overrides, tmp_path) -> None:
    tiny_overrides["train"].update({"batch_size": 16, "lr": 2e-3, "warmup_steps": 5})
    assert main(train_argv(tiny_dataset, tmp_path / "run", tiny_overrides, "--max-steps", "60")) == 0
    losses = _losses(tmp_path / "run")
    assert len(losses) == 60
    assert np.mean(losses[-15:]) < 0.6 * np.mean(losses[:5])


def test_resume_continues_bit_for_bit(tiny_dataset, tiny_overrides, tmp_path) -> None:
    tiny_overrides["train"]["ckpt_every"] = 3
    tiny_overrides["model"]["dropout"] = 0.1  # dropout draws from the global RNG: resume must restore it
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(train_argv(tiny_dataset, a, tiny_overrides, "--max-steps", "6")) == 0
    b.mkdir()
    shutil.copytree(a / "step_0000003", b / "last")  # as if the run had stopped after step 3
    assert main(train_argv(tiny_dataset, b, tiny_overrides, "--max-steps", "6", "--resume")) == 0
    sa, sb = (
        load_file(str(a / "last" / "train_state.safetensors")),
        load_file(str(b / "last" / "train_state.safetensors")),
    )
    assert sa.keys() == sb.keys()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert _losses(a)[3:] == _losses(b)
    ckpt3 = load_file(str(a / "step_0000003" / "train_state.safetensors"))
    assert not torch.equal(ckpt3["model/proprio_proj.weight"], sa["model/proprio_proj.weight"])  # it did train on


def test_smoke_train_load_predict(tiny_dataset, tiny_overrides, tmp_path) -> None:
    tiny_overrides["train"]["val_every"] = 2
    assert main(train_argv(tiny_dataset, tmp_path / "run", tiny_overrides, "--max-steps", "3")) == 0
    rows = [json.loads(r) for r in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert any("val_pos_err_mm" in r for r in rows)
    assert read_config_file(tmp_path / "run" / "config.yaml")["train"]["max_steps"] == 3
    policy = Policy.load(tmp_path / "run" / "last")
    assert policy.step == 3 and policy.config.model.d_model == 32
    ep = __import__("irdp_data.store", fromlist=["open_dataset"]).open_dataset(tiny_dataset).episode(0)
    obs = {
        "images": ep["camera0_rgb"][8:10],
        "tcp_pos": ep["tcp_pos"][8:10],
        "tcp_quat": ep["tcp_quat"][8:10],
        "wrench": ep["wrench_tcp"][8:10],
    }
    chunk = policy.predict_chunk(obs, torch.Generator().manual_seed(0))
    assert chunk.pos_m.shape == (16, 3) and chunk.quat_xyzw.shape == (16, 4) and chunk.virtual_target_m.shape == (16, 3)
    np.testing.assert_allclose(np.linalg.norm(chunk.quat_xyzw, axis=1), 1.0, atol=1e-9)
    # normalised outputs are clipped to [-1, 1]: positions stay within the training range around the TCP
    assert np.abs(chunk.pos_m - ep["tcp_pos"][9]).max() < 0.2
    again = policy.predict_chunk(obs, torch.Generator().manual_seed(0))
    assert np.array_equal(chunk.pos_m, again.pos_m)


def test_cli_errors_are_one_line(tiny_dataset, tiny_overrides, tmp_path, capsys) -> None:
    assert main(train_argv(tiny_dataset, tmp_path / "r", tiny_overrides, "--set", "model.depth=3")) == 2
    err = capsys.readouterr().err
    assert "unknown keys ['depth']" in err and len(err.strip().splitlines()) == 1
    assert main(train_argv(tiny_dataset, tmp_path / "r", tiny_overrides, "--resume")) == 2
    assert "no checkpoint to resume from" in capsys.readouterr().err
    assert main(train_argv(tmp_path / "missing.zarr", tmp_path / "r", tiny_overrides)) == 2
    assert "not an irdp dataset" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "--resume" in capsys.readouterr().out


def test_an_unknown_variant_is_refused_before_the_data_is_read(tmp_path, capsys) -> None:
    missing, out = tmp_path / "missing.zarr", tmp_path / "run"  # read first, it would be the error
    for given in (["--set", "variant=anything"], ["--variant", "dp", "--set", "variant=anything"]):
        assert main(["--data", str(missing), "--out", str(out), *given]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and "variant: expected one of" in err and "'anything'" in err, err
        assert all(name in err for name in VARIANTS), err
    assert main(["--print-config", "--set", "variant=anything"]) == 2
    assert "variant: expected one of" in capsys.readouterr().err
    (tmp_path / "run.yaml").write_text("variant: dp_typo\n")
    with pytest.raises(ConfigError, match="variant: expected one of .*got 'dp_typo'"):
        resolve_config("default", tmp_path / "run.yaml")
    assert not out.exists()


def test_a_device_torch_cannot_train_on_is_refused_before_the_data_is_read(tmp_path, capsys) -> None:
    missing, out = tmp_path / "missing.zarr", tmp_path / "run"
    for device in ("mps", "meta", "gpu", "cuda:x"):
        assert main(["--data", str(missing), "--out", str(out), "--set", f"train.device={device}"]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and "train.device: expected auto, cpu, cuda or cuda:N" in err and device in err, err
    for device in ("auto", "cpu", "cuda", "cuda:1"):
        assert resolve_config("default", None, {"train": {"device": device}}).train.device == device
    assert not out.exists()


def test_presets_variants_and_print_config(tmp_path, capsys) -> None:
    paper = resolve_config("paper")
    assert (paper.model.n_layers, paper.model.n_heads, paper.model.d_model) == (7, 4, 768)
    assert (paper.window.horizon, paper.window.n_obs_steps, paper.diffusion.train_steps) == (16, 2, 100)
    assert resolve_config("default") == RunConfig()  # the dataclass defaults are the default preset
    assert preset_names() == ["default", "paper", "reduced"]
    # the reduced reproduction's preset: the tables' variants layer on it (a --set would win over them)
    reduced = resolve_config("reduced")
    assert (reduced.window.n_obs_steps, reduced.window.crop_hw, reduced.diffusion.prediction) == (1, (48, 48), "sample")
    assert resolve_config("reduced", variant="eps").diffusion.prediction == "eps"
    assert resolve_config("reduced", variant="vpred").diffusion.prediction == "v"
    assert resolve_config("reduced", variant="dp").window.n_obs_steps == 1
    # a preset file holds only what differs from the dataclass defaults: no default is written twice
    defaults = config_to_dict(RunConfig())
    for name in preset_names():
        for section, values in read_preset(name).items():
            for key, value in values.items():
                assert value != defaults[section][key], (name, section, key)
    # --print-config writes the whole configuration; as --config FILE it gives the same run as --preset
    assert main(["--preset", "paper", "--print-config"]) == 0
    printed = tmp_path / "paper.yaml"
    printed.write_text(capsys.readouterr().out)
    written = read_config_file(printed)
    for section in fields(RunConfig):
        value = getattr(RunConfig(), section.name)
        if hasattr(value, "__dataclass_fields__"):
            assert set(written[section.name]) == {f.name for f in fields(value)}, section.name
    assert resolve_config("default", printed) == paper != RunConfig()
    with pytest.raises(ConfigError, match="--preset: expected one of"):
        resolve_config("tiny")
    tiny = {"model": {"d_model": 32, "n_layers": 1, "vision_width": 16, "unet_dims": [32, 64]}}
    for name in VARIANTS:
        cfg = resolve_config("default", None, tiny, variant=name)
        assert cfg.variant == name
        build_model(cfg)


def test_presets_ship_as_package_data() -> None:
    """An installed irdp-train --preset NAME reads the YAML files, so the wheel must carry them."""
    import fnmatch
    import tomllib

    pyproject = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())
    globs = pyproject["tool"]["setuptools"]["package-data"]["irdp_model.presets"]
    assert (PRESET_DIR / "__init__.py").is_file()  # a package, so packages.find includes it
    for path in PRESET_DIR.glob("*.yaml"):
        assert any(fnmatch.fnmatch(path.name, g) for g in globs), path.name


def test_lr_schedule() -> None:
    assert lr_factor(0, 10, 100) == pytest.approx(0.1)
    assert lr_factor(9, 10, 100) == pytest.approx(1.0)
    assert lr_factor(55, 10, 100) == pytest.approx(0.5)
    assert lr_factor(100, 10, 100) == pytest.approx(0.0)
