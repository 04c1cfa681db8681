"""Atomic training checkpoints: the inference `Policy` files plus everything `--resume` needs.

    <ckpt>/config.json, normalizer.json, model.safetensors   (Policy.load reads these; EMA weights)
    <ckpt>/train_state.safetensors   raw weights, EMA weights, AdamW moments, RNG states
    <ckpt>/train_state.json          step, AdamW hyper-parameters, EMA bookkeeping

A checkpoint is written into a temporary sibling folder and renamed into place; a previous
version is moved aside first and deleted after, so at any instant either the old or the new
folder is complete (`load_train_state` falls back to the moved-aside one after a crash).
"""

from __future__ import annotations

import json
import shutil
import uuid
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from irdp_data.errors import DatasetError

__all__ = ["write_checkpoint", "load_train_state", "find_checkpoint"]


def _optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = opt.state_dict()
    tensors = {}
    for idx, state in sd["state"].items():
        for key, value in state.items():
            tensors[f"optim/{idx}/{key}"] = value.detach().cpu().contiguous() if torch.is_tensor(value) else torch.tensor(value)
    return tensors, {"param_groups": sd["param_groups"]}


def _optimizer_state(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        if name.startswith("optim/"):
            _, idx, key = name.split("/", 2)
            state.setdefault(int(idx), {})[key] = value
    return {"state": state, "param_groups": meta["param_groups"]}


def write_checkpoint(
    folder: Path,
    policy_writer: Any,
    model: torch.nn.Module,
    ema_model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    rng: dict[str, torch.Tensor],
    meta: dict[str, Any],
) -> None:
    """`policy_writer(path)` writes the Policy files (EMA weights); the rest goes in train_state.*."""
    folder = Path(folder)
    tmp = folder.parent / f".{folder.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir(parents=True)
    policy_writer(tmp)
    tensors = {f"model/{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tensors.update({f"ema/{k}": v.detach().cpu().contiguous() for k, v in ema_model.state_dict().items()})
    opt_tensors, opt_meta = _optimizer_tensors(optimizer)
    tensors.update(opt_tensors)
    tensors.update({f"rng/{k}": v.cpu().contiguous() for k, v in rng.items()})
    save_file(tensors, str(tmp / "train_state.safetensors"))
    (tmp / "train_state.json").write_text(json.dumps({**meta, "optimizer": opt_meta}, indent=1))
    aside = folder.parent / f".{folder.name}.old"
    if folder.exists():
        shutil.rmtree(aside, ignore_errors=True)
        folder.rename(aside)
    tmp.rename(folder)
    shutil.rmtree(aside, ignore_errors=True)


def find_checkpoint(folder: Path) -> Path | None:
    """The complete checkpoint at `folder`, or the one moved aside by a write that crashed."""
    folder = Path(folder)
    for candidate in (folder, folder.parent / f".{folder.name}.old"):
        if (candidate / "train_state.json").is_file() and (candidate / "train_state.safetensors").is_file():
            return candidate
    return None


def load_train_state(
    folder: Path, model: torch.nn.Module, ema_model: torch.nn.Module, optimizer: torch.optim.Optimizer
) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """Restore weights, EMA and optimizer in place; returns (meta, rng tensors)."""
    found = find_checkpoint(folder)
    if found is None:
        raise DatasetError(f"{folder}: no checkpoint to resume from")
    tensors = load_file(str(found / "train_state.safetensors"))
    meta = json.loads((found / "train_state.json").read_text())
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model/")})
    ema_model.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("ema/")})
    optimizer.load_state_dict(_optimizer_state(tensors, meta["optimizer"]))
    return meta, {k[4:]: v for k, v in tensors.items() if k.startswith("rng/")}
