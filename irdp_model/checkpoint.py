"""Atomic training checkpoints: the inference `Policy` files plus everything `--resume` needs.

    <ckpt>/config.json, normalizer.json, model.safetensors   (Policy.load reads these; EMA weights)
    <ckpt>/train_state.safetensors   raw weights, EMA weights, AdamW moments, RNG states
    <ckpt>/train_state.json          step, AdamW hyper-parameters, EMA bookkeeping

A checkpoint is written into a temporary sibling folder and renamed into place; a previous
version is moved aside first and deleted after, so at any instant either the old or the new
folder is complete (`load_train_state` falls back to the moved-aside one after a crash).

Loading trusts nothing in the folder: `safetensors_header` reads and checks a weights file's
header (its first 8 + N bytes) without loading a tensor, and `check_against_weights` compares a
config with it before any layer is built: a config that asks for 10^9 layers or a 10^6-wide
model is refused in milliseconds, not after building for a minute or allocating terabytes.
`read_policy_config` checks every field of a policy's config.json (its format, step, versions,
stored ingest configuration and each RunConfig field, with bounds on the sizes the weights do not
fix), and `load_weights` refuses NaN or inf in any floating-point tensor. Every problem is a
one-line CheckpointError naming the file (and the field).
"""

from __future__ import annotations

import json
import shutil
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from irdp_data.config import load_config
from irdp_data.errors import CheckpointError, ConfigError, IrdpError
from irdp_model.config import RunConfig

__all__ = [
    "CHECKPOINT_FORMAT",
    "read_policy_config",
    "write_checkpoint",
    "load_train_state",
    "find_checkpoint",
    "safetensors_header",
    "read_json",
    "check_against_weights",
    "load_weights",
]

CHECKPOINT_FORMAT = 1  # config.json's "format": the layout this code reads and writes
_MAX_HEADER_BYTES = 100 * 2**20  # safetensors' own limit
# Sizes a config sets that the weights do not fix, bounded before anything is built from them.
_MAX_IMAGE_SIDE = 4096  # window.image_hw [px]: every frame is resized to it at each step
_MAX_DIFFUSION_STEPS = 10_000  # diffusion.train_steps: the noise schedule is built step by step at load
_META_TYPES = {"format": int, "config": dict, "step": int, "versions": dict, "ingest_config": dict}
_DTYPE_BYTES = {
    "BOOL": 1,
    "U8": 1,
    "I8": 1,
    "F8_E4M3": 1,
    "F8_E5M2": 1,
    "I16": 2,
    "U16": 2,
    "F16": 2,
    "BF16": 2,
    "I32": 4,
    "U32": 4,
    "F32": 4,
    "I64": 8,
    "U64": 8,
    "F64": 8,
}


def read_json(path: Path) -> Any:
    """A checkpoint's JSON file, or a one-line CheckpointError."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing") from None
    except (ValueError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{path}: not valid JSON ({err})") from None


def read_policy_config(path: Path) -> tuple[RunConfig, int]:
    """A policy checkpoint's config.json -> (its RunConfig, the training step), every field checked."""
    meta = read_json(path)
    if not isinstance(meta, dict) or not isinstance(meta.get("config"), dict):
        raise CheckpointError(f"{path}: expected an object with a 'config' object, got {str(meta)[:60]}")
    _check_meta(path, meta)
    # checkpoints written before window.fast_lag_steps existed paired each action with its own step's wrench
    window = meta["config"].get("window", {})
    if isinstance(window, dict):
        window.setdefault("fast_lag_steps", 0)
    try:
        cfg = load_config(RunConfig, None, meta["config"])
    except ConfigError as err:
        raise CheckpointError(f"{path}: config: {err}") from None
    w, steps = cfg.window, cfg.diffusion.train_steps
    checks = [  # (field, value, within bounds, what is expected)
        ("window.image_hw", list(w.image_hw), max(w.image_hw) <= _MAX_IMAGE_SIDE, f"sides <= {_MAX_IMAGE_SIDE} px"),
        ("diffusion.train_steps", steps, steps <= _MAX_DIFFUSION_STEPS, f"<= {_MAX_DIFFUSION_STEPS}"),
    ]
    for name, value, ok, expected in checks:
        if not ok:
            raise CheckpointError(f"{path}: config.{name}: expected {expected}, got {value!r:.60}")
    return cfg, meta.get("step", 0)


def _check_meta(path: Path, meta: dict[str, Any]) -> None:
    """config.json's own fields: known keys of the right types, this format, a step >= 0."""
    for key, value in meta.items():
        want = _META_TYPES.get(key)
        if want is None:
            raise CheckpointError(f"{path}: unknown field {key!r:.40}; expected some of {sorted(_META_TYPES)}")
        if type(value) is not want:  # not isinstance: a bool is an int
            raise CheckpointError(f"{path}: {key}: expected {want.__name__}, got {value!r:.40}")
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: format: expected {CHECKPOINT_FORMAT}, got {meta.get('format')!r}")
    if meta.get("step", 0) < 0:
        raise CheckpointError(f"{path}: step: expected >= 0, got {meta['step']}")
    if not all(isinstance(v, str) for v in meta.get("versions", {}).values()):
        raise CheckpointError(f"{path}: versions: expected package -> version strings")
    if "ingest_config" in meta:
        from irdp_data.live import stored_config

        try:
            stored_config(meta["ingest_config"])
        except (ConfigError, TypeError, ValueError) as err:
            raise CheckpointError(f"{path}: ingest_config: {err}") from None


def safetensors_header(path: Path) -> dict[str, tuple[str, tuple[int, ...]]]:
    """name -> (dtype, shape) from a safetensors file's header, checked against the file's size
    (every tensor's byte range inside the file, sized by its dtype and shape, none overlapping)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(8)
            if len(head) < 8:
                raise CheckpointError(f"{path}: truncated safetensors file ({size} bytes)")
            n = int.from_bytes(head, "little")
            if n > min(_MAX_HEADER_BYTES, size - 8):
                raise CheckpointError(f"{path}: corrupt safetensors file (header of {n} bytes in a file of {size})")
            header = json.loads(f.read(n))
    except OSError as err:
        raise CheckpointError(f"{path}: cannot read ({err.strerror or err})") from None
    except (ValueError, UnicodeDecodeError) as err:
        raise CheckpointError(f"{path}: corrupt safetensors header ({err})") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{path}: corrupt safetensors header (not a JSON object)")
    out: dict[str, tuple[str, tuple[int, ...]]] = {}
    spans = []
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        try:
            dtype, shape, (lo, hi) = entry["dtype"], tuple(int(d) for d in entry["shape"]), entry["data_offsets"]
            nbytes = _DTYPE_BYTES[dtype] * int(np.prod(shape, dtype=np.float64))
        except (KeyError, TypeError, ValueError):
            raise CheckpointError(f"{path}: corrupt safetensors header (entry {name!r})") from None
        if min(shape, default=0) < 0 or not 0 <= lo <= hi or hi - lo != nbytes:
            raise CheckpointError(
                f"{path}: corrupt safetensors header ({name}: shape {shape} {dtype}, bytes {lo}..{hi})"
            )
        spans.append((lo, hi))
        out[name] = (dtype, shape)
    spans.sort()
    end = 0
    for lo, hi in spans:
        if lo < end:
            raise CheckpointError(f"{path}: corrupt safetensors header (overlapping tensors)")
        end = hi
    if 8 + n + end != size:
        raise CheckpointError(
            f"{path}: truncated or corrupt safetensors file ({size} bytes, the header needs {8 + n + end})"
        )
    return out


def check_against_weights(path: Path, cfg: Any, build: Any, header: dict[str, tuple[str, tuple[int, ...]]]) -> None:
    """Refuse a config whose model would not have the weights' shapes, before building it.

    First cheap bounds from the header (the sizes that make building expensive cannot exceed what
    the weights hold), then the model built on torch's "meta" device (no memory) and compared
    name by name with the header.
    """
    n_tensors = len(header)
    widest = max((max(shape, default=1) for _, shape in header.values()), default=0)
    m, w = cfg.model, cfg.window
    bounds = {
        "model.n_layers": (m.n_layers, n_tensors),
        "model.d_model": (m.d_model, widest),
        "model.d_model * model.mlp_ratio": (m.d_model * m.mlp_ratio, widest),
        "window.horizon": (w.horizon, widest),
    }
    for name, (value, limit) in bounds.items():
        if value > limit:
            raise CheckpointError(
                f"{path}: config {name}={value} does not match the weights (at most {limit} from their shapes)"
            )
    try:
        with torch.device("meta"):
            model = build(cfg)
    except IrdpError:
        raise
    except Exception as err:  # noqa: BLE001  (a config the model cannot be built from)
        raise CheckpointError(f"{path}: cannot build the model of its config ({type(err).__name__}: {err})") from None
    want = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    have = {k: shape for k, (_, shape) in header.items()}
    missing, extra = sorted(set(want) - set(have)), sorted(set(have) - set(want))
    wrong = sorted(k for k in set(want) & set(have) if want[k] != have[k])
    if missing or extra or wrong:
        what = [f"{len(missing)} missing (e.g. {missing[0]})"] if missing else []
        what += [f"{len(extra)} unexpected (e.g. {extra[0]})"] if extra else []
        what += (
            [f"{len(wrong)} of other shapes (e.g. {wrong[0]}: config {want[wrong[0]]}, weights {have[wrong[0]]})"]
            if wrong
            else []
        )
        raise CheckpointError(f"{path}: config does not match the weights: " + ", ".join(what))


def load_weights(path: Path) -> dict[str, torch.Tensor]:
    """safetensors' load_file with its failures as a CheckpointError (the header was checked first);
    a floating-point tensor holding NaN or inf is refused (a policy of it answers NaN targets)."""
    try:
        tensors = load_file(str(path))
    except Exception as err:  # noqa: BLE001  (safetensors raises its own error types)
        raise CheckpointError(f"{path}: cannot load the weights ({type(err).__name__}: {err})") from None
    for name, t in tensors.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise CheckpointError(f"{path}: weight {name} holds {bad} NaN or inf value(s) of {t.numel()}")
    return tensors


def _optimizer_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = opt.state_dict()
    tensors = {}
    for idx, state in sd["state"].items():
        for key, value in state.items():
            tensors[f"optim/{idx}/{key}"] = (
                value.detach().cpu().contiguous() if torch.is_tensor(value) else torch.tensor(value)
            )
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
        raise CheckpointError(f"{folder}: no checkpoint to resume from")
    weights = found / "train_state.safetensors"
    header = safetensors_header(weights)
    want = {f"model/{k}": tuple(v.shape) for k, v in model.state_dict().items()}
    wrong = sorted(k for k, shape in want.items() if k not in header or header[k][1] != shape)
    if wrong:
        raise CheckpointError(
            f"{weights}: does not match the run's model ({len(wrong)} weights missing or of other shapes, e.g. {wrong[0]})"
        )
    tensors = load_weights(weights)
    meta = read_json(found / "train_state.json")
    try:
        model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model/")})
        ema_model.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("ema/")})
        optimizer.load_state_dict(_optimizer_state(tensors, meta["optimizer"]))
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"{found}: train state does not fit the run ({type(err).__name__}: {err})") from None
    return meta, {k[4:]: v for k, v in tensors.items() if k.startswith("rng/")}
