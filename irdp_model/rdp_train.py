"""Two-stage training of the RDP baseline, what `irdp-train --variant rdp` runs (irdp_model/rdp.py).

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
Single process (no DDP): the RDP baseline is small.
"""

from __future__ import annotations

import copy
import json
import os
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
from safetensors.torch import save_file
from tqdm import tqdm

from irdp_data.config import config_to_dict, save_config
from irdp_data.errors import ConfigError
from irdp_data.store import open_dataset
from irdp_model.checkpoint import find_checkpoint, load_train_state, write_checkpoint
from irdp_model.diffusion import NoiseSchedule, ddim_sample
from irdp_model.normalizer import Normalizer
from irdp_model.policy import build_model
from irdp_model.rdp import RDP, at_loss
from irdp_model.rdp_runner import RDPPolicy
from irdp_model.train import _to, _train_loader, ema_update, lr_factor, model_inputs, setup_distributed
from irdp_model.windows import WindowDataset, action_layout, collate, split_episodes

__all__ = ["train_rdp", "latent_stats", "tokenizer_errors"]


def _log(out: Path, row: dict[str, Any]) -> None:
    with open(out / "metrics.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")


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


def _train_tokenizer(
    model: RDP,
    cfg: Any,
    out: Path,
    normalizer: Normalizer,
    train_set: WindowDataset,
    val_set: WindowDataset | None,
    resume: bool,
    progress: bool,
) -> None:
    """Stage 1; leaves the tokenizer's EMA weights in `model.at`."""
    r, tc = cfg.rdp, cfg.train
    at = model.at
    ema = copy.deepcopy(at).eval().requires_grad_(False)
    opt = torch.optim.AdamW(at.parameters(), lr=r.at_lr, weight_decay=tc.weight_decay, betas=(0.95, 0.999))
    folder, step = out / "at" / "last", 0
    if resume and find_checkpoint(folder) is not None:
        step = int(load_train_state(folder, at, ema, opt)[0]["step"])
    action = normalizer.normalize("action", torch.from_numpy(train_set.action))
    wrench = normalizer.normalize("wrench", torch.from_numpy(train_set.wrench))
    warmup = min(tc.warmup_steps, r.at_steps)

    def save() -> None:
        meta = {"step": step, "stage": "at", "normalizer": normalizer.to_json()}
        write_checkpoint(folder, lambda p: _save_tokenizer(p, ema, cfg, normalizer, step), at, ema, opt, {}, meta)

    def validate() -> dict[str, float]:
        return tokenizer_errors(ema, normalizer, val_set) if val_set is not None else {}

    bar = tqdm(total=r.at_steps, initial=step, desc="rdp tokenizer", disable=not progress, dynamic_ncols=True)
    t0, steps0 = time.perf_counter(), step
    while step < r.at_steps:
        gen = torch.Generator().manual_seed(tc.seed * 1_000_003 + step)  # (seed, step): resumable without RNG state
        idx = torch.randint(0, len(action), (r.at_batch_size,), generator=gen)
        eps = torch.randn((r.at_batch_size, r.latent_steps, r.latent_dim), generator=gen)
        for group in opt.param_groups:
            group["lr"] = r.at_lr * lr_factor(step, warmup, r.at_steps)
        loss, parts = at_loss(at, action[idx], wrench[idx], eps, r.kl_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(at.parameters(), tc.grad_clip if tc.grad_clip > 0 else float("inf"))
        opt.step()
        ema_update(ema, at, step, tc.ema_decay)
        step += 1
        bar.update(1)
        rate = (step - steps0) / max(1e-9, time.perf_counter() - t0)
        if step % tc.log_every == 0:
            _log(
                out,
                {
                    "stage": "at",
                    "step": step,
                    "loss": float(loss.detach()),
                    **parts,
                    "grad_norm": float(grad_norm),
                    "steps_per_s": rate,
                },
            )
        if tc.val_every and step % tc.val_every == 0 and step < r.at_steps:
            _log(out, {"stage": "at", "step": step, **validate()})
            save()
    bar.close()
    if steps0 < r.at_steps or not (folder / "config.json").is_file():
        _log(out, {"stage": "at", "step": step, **validate()})
        save()
    at.load_state_dict(ema.state_dict())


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
            batch = _to(collate([val_set[j] for j in idx[i : i + tc.batch_size]]), device)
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


def train_rdp(args: Any, cfg: Any) -> Path:
    """Both stages into `args.out` (see the module docstring); returns the stage-2 checkpoint folder."""
    tc, out = cfg.train, Path(args.out)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise ConfigError("--variant rdp: trains in one process (no torchrun / DDP)")
    _, _, device = setup_distributed(tc.device)
    if tc.threads > 0:
        torch.set_num_threads(tc.threads)
    if not args.resume and any((out / p).exists() for p in ("last", "at/last")):
        raise ConfigError(f"{out}: already holds a run; pass --resume to continue it or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    save_config(cfg, out / "config.yaml")
    ds = open_dataset(args.data)
    train_eps, val_eps = split_episodes(ds.n_episodes, cfg.window.val_fraction, tc.seed)
    train_set = WindowDataset(args.data, cfg.window, train_eps, augment=True)
    val_set = WindowDataset(args.data, cfg.window, val_eps, augment=False) if val_eps else None
    normalizer = Normalizer(train_set.lowdim_stats())
    torch.manual_seed(tc.seed)
    model: RDP = build_model(cfg)  # type: ignore[assignment]
    progress = not args.no_progress

    # stage 1: the tokenizer
    _train_tokenizer(model, cfg, out, normalizer, train_set, val_set, args.resume, progress)
    model.at.requires_grad_(False).eval()
    normalizer = Normalizer({**normalizer.stats, "latent": latent_stats(model, normalizer, train_set)})

    # stage 2: the latent diffusion policy
    model = model.to(device)
    ema = copy.deepcopy(model).eval().requires_grad_(False)
    vision, rest = model.ldp.param_groups()
    groups = [{"params": rest, "lr": tc.lr, "base_lr": tc.lr}]
    if vision:
        groups.append({"params": vision, "lr": tc.lr * tc.vision_lr_scale, "base_lr": tc.lr * tc.vision_lr_scale})
    optimizer = torch.optim.AdamW(groups, lr=tc.lr, weight_decay=tc.weight_decay, betas=(0.95, 0.999))
    schedule = NoiseSchedule(cfg.diffusion)
    noise_gen = torch.Generator(device="cpu").manual_seed(tc.seed * 7919)
    step = 0
    if args.resume and find_checkpoint(out / "last") is not None:
        meta, rng = load_train_state(out / "last", model, ema, optimizer)
        step, normalizer = int(meta["step"]), Normalizer.from_json(meta["normalizer"])
        torch.set_rng_state(rng["torch"])
        noise_gen.set_state(rng["noise"])

    def save(name: str) -> None:
        policy = RDPPolicy(cfg, ema, normalizer, device, step=step)
        meta = {"step": step, "stage": "ldp", "world_size": 1, "normalizer": normalizer.to_json()}
        rng = {"torch": torch.get_rng_state(), "noise": noise_gen.get_state()}
        write_checkpoint(out / name, policy.save, model, ema, optimizer, rng, meta)
        model.train()  # Policy() put the EMA copy in eval mode; the trained copy stays in train mode

    loader = iter(_train_loader(SimpleNamespace(cfg=cfg, train_set=train_set, step=step, rank=0, world=1)))
    model.train()
    model.at.eval()
    bar = tqdm(total=tc.max_steps, initial=step, desc="rdp latent diffusion", disable=not progress, dynamic_ncols=True)
    t0, steps0 = time.perf_counter(), step
    while step < tc.max_steps:
        factor = lr_factor(step, tc.warmup_steps, tc.max_steps)
        for group in optimizer.param_groups:
            group["lr"] = group["base_lr"] * factor
        images, proprio, wrench, action = model_inputs(_to(next(loader), device), normalizer)
        with torch.no_grad():
            latent = normalizer.normalize("latent", model.at.encode(action, wrench)[0])
        eps = torch.randn(latent.shape, generator=noise_gen).to(device)
        k = torch.randint(0, cfg.diffusion.train_steps, (latent.shape[0],), generator=noise_gen).to(device)
        pred = model.ldp(images, proprio, wrench, schedule.add_noise(latent, eps, k), k)
        loss = ((pred - schedule.target(latent, eps, k)) ** 2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(
            model.ldp.parameters(), tc.grad_clip if tc.grad_clip > 0 else float("inf")
        )
        optimizer.step()
        ema_update(ema.ldp, model.ldp, step, tc.ema_decay)
        step += 1
        bar.update(1)
        rate = (step - steps0) / max(1e-9, time.perf_counter() - t0)
        if step % tc.log_every == 0:
            _log(
                out,
                {
                    "stage": "ldp",
                    "step": step,
                    "loss": float(loss.detach()),
                    "grad_norm": float(grad_norm),
                    "lr": optimizer.param_groups[0]["lr"],
                    "steps_per_s": rate,
                    "samples_per_s": rate * tc.batch_size,
                },
            )
        if tc.val_every and step % tc.val_every == 0 and step < tc.max_steps:
            _log(out, {"stage": "ldp", "step": step, **_validate_ldp(ema, normalizer, schedule, val_set, cfg, device)})
            save("last")
        if tc.ckpt_every and step % tc.ckpt_every == 0:
            save(f"step_{step:07d}")
    bar.close()
    if steps0 < tc.max_steps or not (out / "last" / "config.json").is_file():
        _log(out, {"stage": "ldp", "step": step, **_validate_ldp(ema, normalizer, schedule, val_set, cfg, device)})
        save("last")
    return out / "last"
