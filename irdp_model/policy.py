"""`Policy`: a trained network with its configuration, normaliser and noise schedule.

A checkpoint is a folder (never a pickle):
    config.json          resolved RunConfig, versions, training step
    normalizer.json      min/max of proprio, wrench (per dimension) and action (per chunk row and dimension)
    model.safetensors    inference weights (the EMA weights when training wrote them)

Inputs are built from raw observations by the same functions the training dataset uses
(`irdp_model.windows.make_proprio`, `image_transform`), so deployment matches training.

Time indexing of a chunk (what a runner needs): row j of a chunk is the pose target for grid
step t - h_o + 1 + j, t being the last observed step; row h_o - 1 is "now" and row h_o the next
10 Hz step. The dataset's actions are recorded TCP poses, so executing row h_o - 1 re-commands
the current pose; closed-loop runners therefore usually execute row h_o - 1 + l with latency l >= 1.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import save_file

from irdp_data.config import config_to_dict
from irdp_data.errors import DatasetError
from irdp_model.actions import point_to_absolute, pose_from_vector, to_absolute
from irdp_model.checkpoint import CHECKPOINT_FORMAT
from irdp_model.config import RunConfig
from irdp_model.diffusion import NoiseSchedule, ddim_sample
from irdp_model.model import ImplicitRDP, SlowContext
from irdp_model.normalizer import Normalizer
from irdp_model.windows import action_dim, action_layout, image_transform, make_proprio, proprio_dim

__all__ = ["Policy", "ActionChunk", "build_model", "chunk_wrench_rows", "versions"]


def versions() -> dict[str, str]:
    import safetensors

    from irdp_data import __version__

    return {
        "irdp": __version__,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "safetensors": safetensors.__version__,
    }


def build_model(cfg: RunConfig) -> ImplicitRDP:
    w = cfg.window
    if cfg.architecture == "rdp":  # the RDP baseline: tokenizer + latent diffusion
        from irdp_model.rdp import RDP

        return RDP(
            cfg.rdp,
            cfg.model,
            action_dim=action_dim(w),
            proprio_dim=proprio_dim(w),
            horizon=w.horizon,  # type: ignore[return-value]
            n_obs_steps=w.n_obs_steps,
            use_images=w.use_images,
            fast_lag_steps=w.fast_lag_steps,
        )
    return ImplicitRDP(
        cfg.model,
        action_dim=action_dim(w),
        proprio_dim=proprio_dim(w),
        horizon=w.horizon,
        n_obs_steps=w.n_obs_steps,
        use_images=w.use_images,
        fast_lag_steps=w.fast_lag_steps,
    )


def chunk_wrench_rows(history: list[np.ndarray], t_index: int, n_obs_steps: int, length: int, lag: int) -> np.ndarray:
    """Wrench rows for the first `length` rows of a chunk whose newest slow observation is step
    `t_index`: steps t - h_o + 1 - lag .. t - h_o + length - lag (`window.fast_lag_steps`), steps
    before the episode repeating its first row (the dataset's edge padding) and steps not
    observed yet holding the newest observed row (none when lag >= latency)."""
    first = t_index - n_obs_steps + 1 - lag
    idx = np.clip(np.arange(first, first + length), 0, len(history) - 1)
    return np.stack([history[j] for j in idx])


@dataclass
class ActionChunk:
    """A decoded chunk (L rows): absolute TCP targets and, when trained with them, the auxiliary outputs."""

    pos_m: np.ndarray  # (L, 3) world TCP position targets
    quat_xyzw: np.ndarray  # (L, 4) world TCP orientation targets
    raw: np.ndarray  # (L, A) the unnormalised augmented action as the model predicts it
    virtual_target_m: np.ndarray | None = None  # (L, 3) world x_vt (aux_target == "virtual_target")
    stiffness_n_per_m: np.ndarray | None = None  # (L,) k_adp
    wrench: np.ndarray | None = None  # (L, 6) predicted wrench (aux_target == "force")


class Policy:
    def __init__(
        self,
        config: RunConfig,
        model: ImplicitRDP,
        normalizer: Normalizer,
        device: str | torch.device = "cpu",
        step: int = 0,
    ) -> None:
        self.config = config
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.normalizer = normalizer
        self.schedule = NoiseSchedule(config.diffusion)
        self.step = step

    # -- checkpoints ---------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu") -> Policy:
        """Load a checkpoint folder (e.g. runs/flip/last). Reads JSON and safetensors only."""
        path = Path(path)
        for name in ("config.json", "normalizer.json", "model.safetensors"):
            if not (path / name).is_file():
                raise DatasetError(f"{path}: not an irdp checkpoint (missing {name})")
        from irdp_model.checkpoint import (
            check_against_weights,
            load_weights,
            read_json,
            read_policy_config,
            safetensors_header,
        )

        cfg, step = read_policy_config(path / "config.json")
        make = cls
        if cfg.architecture == "rdp" and cls is Policy:  # the RDP baseline: latent sampling + tokenizer decoding
            from irdp_model.rdp_runner import RDPPolicy

            make = RDPPolicy
        weights = path / "model.safetensors"
        check_against_weights(weights, cfg, build_model, safetensors_header(weights))  # before building anything
        normalizer = Normalizer.load_checked(path / "normalizer.json", read_json(path / "normalizer.json"))
        model = build_model(cfg)
        model.load_state_dict(load_weights(weights))
        return make(cfg, model, normalizer, device, step=step)

    def save(self, path: str | Path, extra_meta: dict[str, Any] | None = None) -> None:
        """Write the three files into `path` (an existing folder; the caller makes it atomic)."""
        path = Path(path)
        state = {k: v.detach().cpu().contiguous() for k, v in self.model.state_dict().items()}
        save_file(
            state,
            str(path / "model.safetensors"),
            metadata={"format": "irdp-policy", "version": str(CHECKPOINT_FORMAT)},
        )
        meta = {
            "format": CHECKPOINT_FORMAT,
            "config": config_to_dict(self.config),
            "versions": versions(),
            "step": self.step,
            **(extra_meta or {}),
        }
        (path / "config.json").write_text(json.dumps(meta, indent=1))
        (path / "normalizer.json").write_text(json.dumps(self.normalizer.to_json(), indent=1))

    # -- model inputs from raw observations ----------------------------------------------
    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x, dtype=np.float32), device=self.device)

    @torch.no_grad()
    def encode_slow(
        self,
        images_uint8: np.ndarray | None,
        tcp_pos_m: np.ndarray,
        tcp_quat_xyzw: np.ndarray,
        wrench: np.ndarray | None = None,
    ) -> SlowContext:
        """Slow context from the last h_o raw observations: images (h_o, H, W, 3) uint8 RGB (or None
        for a model without images), TCP poses (h_o, 3) + (h_o, 4), and for force_input == 'slow'
        the observed wrench (h_o, 6). Batch size 1."""
        w = self.config.window
        h_o = w.n_obs_steps
        proprio = make_proprio(
            np.asarray(tcp_pos_m, np.float64)[None, -h_o:], np.asarray(tcp_quat_xyzw, np.float64)[None, -h_o:], w
        )
        proprio_n = self.normalizer.normalize("proprio", self._tensor(proprio))
        imgs = None
        if w.use_images:
            if images_uint8 is None:
                raise ValueError("encode_slow: this policy was trained with images")
            imgs = image_transform(np.asarray(images_uint8)[-h_o:], w, None)[None].to(self.device)
        wrench_n = None
        if self.model.slow_force_proj is not None:
            if wrench is None:
                raise ValueError("encode_slow: a model without SSL needs the observed wrench (h_o, 6)")
            wrench_n = self.normalizer.normalize("wrench", self._tensor(np.asarray(wrench)[None, -h_o:]))
        return self.model.encode_slow(imgs, proprio_n, wrench_n)

    @torch.no_grad()
    def encode_fast(self, wrench: np.ndarray) -> torch.Tensor | None:
        """Raw wrench rows (L, 6) from chunk row 0 (step t - h_o + 1) onward -> fast tokens (1, L, D); None without SSL."""
        if not self.model.uses_fast:
            return None
        return self.model.encode_fast(self.normalizer.normalize("wrench", self._tensor(wrench)[None]))

    def initial_noise(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """A^K for one chunk, (1, horizon, A); the runner caches it and slices prefixes."""
        w = self.config.window
        return torch.randn((1, w.horizon, action_dim(w)), generator=generator).to(self.device)

    @torch.no_grad()
    def sample(self, slow: SlowContext, fast: torch.Tensor | None, noise: torch.Tensor) -> torch.Tensor:
        """Deterministic DDIM (eta = 0) over a prefix: noise (1, L, A), fast (1, L, D) -> normalised chunk (1, L, A)."""
        return ddim_sample(lambda x, k: self.model.denoise(x, k, slow, fast), noise, self.schedule)

    def decode(self, chunk_n: torch.Tensor, ref_pos_m: np.ndarray, ref_quat_xyzw: np.ndarray) -> ActionChunk:
        """Normalised chunk (1, L, A) or (L, A) -> absolute targets, with the reference = TCP pose at t."""
        w = self.config.window
        raw = self.normalizer.unnormalize("action", chunk_n.reshape(-1, *chunk_n.shape[-2:])[0]).double().cpu().numpy()
        lay = action_layout(w)
        ref_pos, ref_quat = np.asarray(ref_pos_m, np.float64), np.asarray(ref_quat_xyzw, np.float64)
        if w.relative_actions:
            pos, quat = to_absolute(raw[:, lay["pose"]], ref_pos, ref_quat, w.rotation)
        else:
            pos, quat = pose_from_vector(raw[:, lay["pose"]], w.rotation)
        out = ActionChunk(pos_m=pos, quat_xyzw=quat, raw=raw)
        if "virtual_target" in lay:
            vt = raw[:, lay["virtual_target"]]
            out.virtual_target_m = point_to_absolute(vt, ref_pos, ref_quat) if w.relative_actions else vt
            out.stiffness_n_per_m = raw[:, lay["stiffness"]][:, 0]
        if "force" in lay:
            out.wrench = raw[:, lay["force"]]
        return out

    def predict_chunk(self, obs: dict[str, np.ndarray], generator: torch.Generator | None = None) -> ActionChunk:
        """One-shot chunk for open-loop execution (DP baseline, variants without SSL).

        obs: "images" (>= h_o, H, W, 3) uint8, "tcp_pos" (>= h_o, 3), "tcp_quat" (>= h_o, 4),
        "wrench" (>= h_o, 6) at 10 Hz; the last h_o rows are used (an SSL model's fast rows also
        take the `fast_lag_steps` rows before them, the first row repeated when there are fewer).
        For an SSL model the future wrench is unknown: the last observed wrench is held for the
        rest of the chunk (the closed-loop runner streams the real one instead).
        """
        w = self.config.window
        h_o = w.n_obs_steps
        pos, quat = np.asarray(obs["tcp_pos"])[-h_o:], np.asarray(obs["tcp_quat"])[-h_o:]
        wrench = np.asarray(obs["wrench"], np.float64)[-h_o:] if "wrench" in obs else None
        slow = self.encode_slow(obs.get("images"), pos, quat, wrench)
        fast = None
        if self.model.uses_fast:
            if wrench is None:
                raise ValueError("predict_chunk: this SSL policy needs obs['wrench'] (>= h_o, 6)")
            observed = np.asarray(obs["wrench"], np.float64)
            fast = self.encode_fast(chunk_wrench_rows(observed, len(observed) - 1, h_o, w.horizon, w.fast_lag_steps))
        chunk = self.sample(slow, fast, self.initial_noise(generator))
        return self.decode(chunk, pos[-1], quat[-1])
