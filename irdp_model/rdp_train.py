"""Two-stage training of the RDP baseline, what `irdp-train --variant rdp` runs (architecture "rdp", irdp_model/rdp.py).

    irdp-train --variant rdp --data flip.zarr --out runs/flip_rdp            # stage 1, then stage 2
    irdp-train --variant rdp --data flip.zarr --out runs/flip_rdp --resume   # continues either stage
    irdp-train --variant rdp --set rdp.at_steps=500 ...                      # tokenizer steps

Stage 1 (`rdp.at_steps` steps, batch `rdp.at_batch_size`, lr `rdp.at_lr`): the asymmetric tokenizer
as a VAE on the training windows' normalised action chunks and wrench rows (low-dimensional, held
in memory; batch indices and the VAE noise are drawn from (seed, step), so a resumed run draws
what an uninterrupted one would). Its held-out episodes' reconstruction error (posterior mean,
decoded with the recorded wrench) is logged as `at_val_pos_err_mm` / `at_val_rot_err`.
Stage 2 (`train.max_steps` steps, the usual `train.*` settings, windows and augmentation): the
tokenizer frozen (its EMA weights), its posterior-mean latents min-max normalised (the
normaliser's "latent" entry), and the LDP trained on them with the diffusion objective. Validation
samples latents on held-out episodes and decodes them with the recorded wrench (`val_pos_err_mm`).

Run folder: at/last/ (stage 1: tokenizer.safetensors, its train state), last/ (stage 2: a Policy
checkpoint of the whole RDP, `Policy.load` gives an RDPPolicy), step_XXXXXXX/ every
train.ckpt_every stage-2 steps, metrics.jsonl (rows carry "stage": "at" or "ldp"), config.yaml.
Both stages are `Stage`s of the one training loop (irdp_model/train_loop.py `run_stages`): logs (TensorBoard tags at/KEY,
ldp/KEY), the --save-every-min and Ctrl-C saves and --resume work as for every variant; this
module holds only what is RDP's own. Single process (no DDP): the RDP baseline is small.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import save_file

from irdp_data.config import config_to_dict
from irdp_data.errors import ConfigError
from irdp_model.diffusion import NoiseSchedule, ddim_sample
from irdp_model.normalizer import Normalizer
from irdp_model.policies import RDPPolicy
from irdp_model.policy_train import policy_stage
from irdp_model.rdp import RDP, at_loss
from irdp_model.train_loop import Stage, TrainRun, adamw, model_inputs, setup_distributed, to_device, training_data
from irdp_model.windows import WindowDataset, action_layout, collate

__all__ = ["rdp_stages", "RDP_FOLDERS", "latent_stats", "tokenizer_errors"]

RDP_FOLDERS = ("at/last", "last")  # the stages' checkpoints under OUT: the tokenizer's, then the whole RDP's


def _pose_errors(pred_n: torch.Tensor, action_n: torch.Tensor, normalizer: Normalizer, pose: slice) -> dict[str, float]:
    """Mean position error [mm] and mean absolute rotation-parameter error of normalised chunks."""
    err = (normalizer.unnormalize("action", pred_n) - normalizer.unnormalize("action", action_n))[..., pose]
    return {"pos_err_mm": 1000 * float(err[..., :3].norm(dim=-1).mean()), "rot_err": float(err[..., 3:].abs().mean())}


@torch.no_grad()
def tokenizer_errors(
    at: torch.nn.Module, normalizer: Normalizer, dataset: WindowDataset, batch: int = 512
) -> dict[str, float]:
    """Reconstruction error of the tokenizer on every window of `dataset`: posterior mean decoded
    with the recorded wrench; also decoded with the wrench held at its first row (how much the
    decoder uses the force)."""
    action = normalizer.normalize("action", torch.from_numpy(dataset.action))
    wrench = normalizer.normalize("wrench", torch.from_numpy(dataset.wrench))
    pose = action_layout(dataset.cfg)["pose"]
    recon, held = [], []
    for i in range(0, len(action), batch):
        a, w = action[i : i + batch], wrench[i : i + batch]
        mean, _ = at.encode(a, w)
        recon.append(at.decode(mean, w))
        held.append(at.decode(mean, w[:, :1].expand_as(w)))
    rec = _pose_errors(torch.cat(recon), action, normalizer, pose)
    hld = _pose_errors(torch.cat(held), action, normalizer, pose)
    return {
        "at_val_pos_err_mm": rec["pos_err_mm"],
        "at_val_rot_err": rec["rot_err"],
        "at_val_pos_err_held_wrench_mm": hld["pos_err_mm"],
    }


@torch.no_grad()
def latent_stats(
    model: RDP, normalizer: Normalizer, dataset: WindowDataset, batch: int = 512
) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) per latent row and channel of the posterior means of the training windows."""
    action = normalizer.normalize("action", torch.from_numpy(dataset.action))
    wrench = normalizer.normalize("wrench", torch.from_numpy(dataset.wrench))
    means = torch.cat(
        [model.at.encode(action[i : i + batch], wrench[i : i + batch])[0] for i in range(0, len(action), batch)]
    )
    return means.amin(0).numpy(), means.amax(0).numpy()


def _save_tokenizer(path: Path, at: torch.nn.Module, cfg: Any, normalizer: Normalizer, step: int) -> None:
    save_file(
        {k: v.detach().cpu().contiguous() for k, v in at.state_dict().items()}, str(path / "tokenizer.safetensors")
    )
    (path / "config.json").write_text(
        json.dumps({"stage": "at", "config": config_to_dict(cfg), "step": step}, indent=1)
    )
    (path / "normalizer.json").write_text(json.dumps(normalizer.to_json(), indent=1))


def _tokenizer_batches(run: TrainRun) -> Iterator[dict[str, torch.Tensor]]:
    """Stage 1's batches from run.step on: window indices and the VAE noise drawn from (seed, step),
    so a resumed run draws what an uninterrupted one would without an RNG state."""
    r, seed = run.cfg.rdp, run.cfg.train.seed
    action = run.normalizer.normalize("action", torch.from_numpy(run.train_set.action))
    wrench = run.normalizer.normalize("wrench", torch.from_numpy(run.train_set.wrench))
    for step in itertools.count(run.step):
        gen = torch.Generator().manual_seed(seed * 1_000_003 + step)
        idx = torch.randint(0, len(action), (r.at_batch_size,), generator=gen)
        eps = torch.randn((r.at_batch_size, r.latent_steps, r.latent_dim), generator=gen)
        yield {"action": action[idx], "wrench": wrench[idx], "eps": eps}


def _tokenizer_stage(cfg: Any) -> Stage:
    """Stage 1: the tokenizer as a VAE, on the CPU (low-dimensional, held in memory)."""
    r = cfg.rdp
    return Stage(
        r.at_steps,
        min(cfg.train.warmup_steps, r.at_steps),
        r.at_batch_size,
        batches=_tokenizer_batches,
        loss=lambda run, b: at_loss(run.model, b["action"], b["wrench"], b["eps"], r.kl_weight),
        validate=lambda run: tokenizer_errors(run.ema, run.normalizer, run.val_set) if run.val_set is not None else {},
        write_policy=lambda run, path: _save_tokenizer(path, run.ema, run.cfg, run.normalizer, run.step),
        trained=lambda run: (run.model, run.ema),
        folder="at/last",
        name="at",
        desc="rdp tokenizer",
    )


def _ldp_loss(run: TrainRun, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
    """The diffusion objective on the frozen tokenizer's normalised posterior-mean latent."""
    model, normalizer, schedule = run.model, run.normalizer, run.schedule
    images, proprio, wrench, action = model_inputs(to_device(batch, run.device), normalizer)
    with torch.no_grad():
        latent = normalizer.normalize("latent", model.at.encode(action, wrench)[0])
    eps = torch.randn(latent.shape, generator=run.noise_gen).to(run.device)
    k = torch.randint(0, run.cfg.diffusion.train_steps, (latent.shape[0],), generator=run.noise_gen).to(run.device)
    pred = model.ldp(images, proprio, wrench, schedule.add_noise(latent, eps, k), k)
    return ((pred - schedule.target(latent, eps, k)) ** 2).mean(), {}


def _ldp_stage(cfg: Any) -> Stage:
    """Stage 2: the policy stage of every variant (train.* settings, windows, checkpoint files of the
    whole RDP: Policy.load gives an RDPPolicy) on the frozen tokenizer's latent."""
    return dataclasses.replace(
        policy_stage(cfg),
        loss=_ldp_loss,
        validate=lambda run: _validate_ldp(run.ema, run.normalizer, run.schedule, run.val_set, run.cfg, run.device),
        trained=lambda run: (run.model.ldp, run.ema.ldp),
        name="ldp",
        desc="rdp latent diffusion",
        log_offset=cfg.rdp.at_steps,
    )


def _validate_ldp(
    model: RDP, normalizer: Normalizer, schedule: NoiseSchedule, val_set: WindowDataset | None, cfg: Any, device: Any
) -> dict[str, float]:
    """Held-out episodes: diffusion loss on the latent (fixed noise), and the action error of
    DDIM-sampled latents decoded with the recorded wrench."""
    if val_set is None:
        return {}
    gen = torch.Generator().manual_seed(12345)
    tc, pose = cfg.train, action_layout(cfg.window)["pose"]
    n = min(len(val_set), tc.val_batches * tc.batch_size)
    idx = torch.randperm(len(val_set), generator=gen)[:n].tolist()
    losses, errs = [], []
    with torch.no_grad():
        for i in range(0, n, tc.batch_size):
            batch = to_device(collate([val_set[j] for j in idx[i : i + tc.batch_size]]), device)
            images, proprio, wrench, action = model_inputs(batch, normalizer)
            latent = normalizer.normalize("latent", model.at.encode(action, wrench)[0])
            eps = torch.randn(latent.shape, generator=gen).to(device)
            k = torch.randint(0, cfg.diffusion.train_steps, (latent.shape[0],), generator=gen).to(device)
            out = model.ldp(images, proprio, wrench, schedule.add_noise(latent, eps, k), k)
            losses.append(float(((out - schedule.target(latent, eps, k)) ** 2).mean()))
            slow = model.encode_slow(images, proprio)
            noise = torch.randn(latent.shape, generator=gen).to(device)
            sampled = normalizer.unnormalize(
                "latent", ddim_sample(lambda x, kk, slow=slow: model.denoise(x, kk, slow), noise, schedule)
            )
            errs.append(_pose_errors(model.at.decode(sampled, wrench), action, normalizer, pose))
    return {
        "val_loss": float(np.mean(losses)),
        "val_pos_err_mm": float(np.mean([e["pos_err_mm"] for e in errs])),
        "val_rot_err": float(np.mean([e["rot_err"] for e in errs])),
    }


def rdp_stages(data: str | Path, out: str | Path, cfg: Any) -> Iterator[TrainRun]:
    """The two stages for `run_stages`: the tokenizer's run, then (once it is trained) the LDP's."""
    tc = cfg.train
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise ConfigError("--variant rdp: trains in one process (no torchrun / DDP)")
    _, _, device = setup_distributed(tc.device)
    if tc.threads > 0:
        torch.set_num_threads(tc.threads)
    train_set, val_set, normalizer, ingest_config = training_data(data, cfg)
    torch.manual_seed(tc.seed)
    model = RDPPolicy.build_model(cfg)
    out, cpu = Path(out), torch.device("cpu")

    # stage 1: the tokenizer
    at, r = model.at, cfg.rdp
    at_ema = copy.deepcopy(at).eval().requires_grad_(False)
    groups = [{"params": list(at.parameters()), "lr": r.at_lr, "base_lr": r.at_lr}]
    at_opt = torch.optim.AdamW(groups, lr=r.at_lr, weight_decay=tc.weight_decay, betas=(0.95, 0.999))
    run = TrainRun(cfg, out, 0, 1, cpu, at, at, at_ema, at_opt, normalizer, None, None, train_set, val_set)
    run.stage, run.ingest_config = _tokenizer_stage(cfg), ingest_config
    yield run
    at.load_state_dict(at_ema.state_dict())  # stage 2 uses the tokenizer's EMA weights, frozen
    at.requires_grad_(False).eval()
    normalizer = Normalizer({**run.normalizer.stats, "latent": latent_stats(model, run.normalizer, train_set)})

    # stage 2: the latent diffusion policy
    model = model.to(device)
    ema = copy.deepcopy(model).eval().requires_grad_(False)
    optimizer = adamw(tc, model.ldp)
    noise_gen = torch.Generator(device="cpu").manual_seed(tc.seed * 7919)
    schedule = NoiseSchedule(cfg.diffusion)
    model.train()
    model.at.eval()
    run = TrainRun(
        cfg, out, 0, 1, device, model, model, ema, optimizer, normalizer, schedule, noise_gen, train_set, val_set
    )
    run.stage, run.ingest_config = _ldp_stage(cfg), ingest_config
    yield run
