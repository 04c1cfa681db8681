"""`Policy`: the one interface every method's policy has (a trained network with its configuration,
normaliser and noise schedule), and the registry of methods keyed by `RunConfig.architecture`.

    policy = Policy.load("runs/flip/last")     # the class the checkpoint's architecture names
    runner = policy.make_runner(InferenceConfig())   # its closed-loop runner (irdp_model/runners.py)
    chunk = policy.predict_chunk(obs)           # one chunk, open loop

A method subclasses `Policy` and names its `architecture`; defining the class registers it
(irdp_model/policies/__init__.py imports every method, so importing any of this package knows them
all). A method says how to build its network (`build_model`), draw and sample its diffusion
variable (`initial_noise`, `predict_chunk`) and run closed loop (`make_runner`); the rest (checkpoint
files, slow-observation encoding, decoding a chunk into targets) is shared here.

A checkpoint is a folder (never a pickle):
    config.json          resolved RunConfig, versions, training step
    normalizer.json      min/max of proprio, wrench (per dimension) and action (per chunk row and dimension)
    model.safetensors    inference weights (the EMA weights when training wrote them)

Inputs are built from raw observations by the same functions the training dataset uses
(`irdp_model.windows.make_proprio`, `image_transform`), so deployment matches training. Chunk
rows and their time indexing: irdp_model/chunk.py.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from safetensors.torch import save_file

from irdp_data.config import config_to_dict
from irdp_data.errors import CheckpointError, ConfigError, DatasetError
from irdp_model.actions import point_to_absolute, pose_from_vector, to_absolute
from irdp_model.checkpoint import CHECKPOINT_FORMAT
from irdp_model.chunk import ActionChunk
from irdp_model.config import RunConfig
from irdp_model.diffusion import NoiseSchedule, ddim_sample
from irdp_model.inference_config import InferenceConfig
from irdp_model.model import SlowContext
from irdp_model.normalizer import Normalizer
from irdp_model.windows import action_layout, image_transform, make_proprio

__all__ = ["Policy", "policy_class", "build_model", "versions", "CHECKPOINT_FORMAT"]


def versions() -> dict[str, str]:
    import safetensors

    from irdp_data import __version__

    return {
        "irdp": __version__,
        "torch": torch.__version__,
        "numpy": np.__version__,
        "safetensors": safetensors.__version__,
    }


_METHODS: dict[str, type[Policy]] = {}  # RunConfig.architecture -> its Policy class (filled by subclassing)


def policy_class(architecture: str) -> type[Policy]:
    """The Policy class of a method (`RunConfig.architecture`)."""
    if architecture not in _METHODS:
        raise ConfigError(f"architecture: expected one of {sorted(_METHODS)}, got {architecture!r}")
    return _METHODS[architecture]


def build_model(cfg: RunConfig) -> torch.nn.Module:
    """The network of `cfg`'s method, randomly initialised (what training starts from and a checkpoint fills)."""
    return policy_class(cfg.architecture).build_model(cfg)


class Policy:
    """The interface of every method's policy (see the module docstring); not a method itself."""

    architecture: ClassVar[str]  # the RunConfig.architecture this class runs

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "architecture" in cls.__dict__:
            _METHODS[cls.architecture] = cls

    def __init__(
        self,
        config: RunConfig,
        model: torch.nn.Module,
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

    # -- what a method defines ------------------------------------------------------------
    @classmethod
    def build_model(cls, cfg: RunConfig) -> torch.nn.Module:
        """The method's network for `cfg`, randomly initialised."""
        raise NotImplementedError

    @classmethod
    def fitted_stats(cls, cfg: RunConfig) -> dict[str, tuple[int, ...]]:
        """Normaliser entries the method's training fits beyond proprio, wrench and action, with their shapes."""
        return {}

    def initial_noise(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """The diffusion variable's A^K for one chunk (1, rows, channels); runners cache it and slice prefixes."""
        raise NotImplementedError

    def predict_chunk(self, obs: dict[str, np.ndarray], generator: torch.Generator | None = None) -> ActionChunk:
        """One-shot chunk for open-loop execution. obs: "images" (>= h_o, H, W, 3) uint8, "tcp_pos"
        (>= h_o, 3), "tcp_quat" (>= h_o, 4), "wrench" (>= h_o, 6) at 10 Hz; the last h_o rows are used."""
        raise NotImplementedError

    def make_runner(self, cfg: InferenceConfig) -> Any:
        """The method's closed-loop runner (an irdp_model.runners.Runner) for inference settings `cfg`."""
        raise NotImplementedError

    # -- checkpoints ---------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu") -> Policy:
        """Load a checkpoint folder (e.g. runs/flip/last) as the class its architecture names (a
        subclass of `cls`). Reads JSON and safetensors only."""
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
        make = policy_class(cfg.architecture)
        if not issubclass(make, cls):
            raise CheckpointError(
                f"{path}: expected a {cls.__name__} checkpoint, got architecture {cfg.architecture!r} ({make.__name__})"
            )
        weights = path / "model.safetensors"
        check_against_weights(weights, cfg, make.build_model, safetensors_header(weights))  # before building anything
        normalizer = Normalizer.load_checked(path / "normalizer.json", read_json(path / "normalizer.json"))
        model = make.build_model(cfg)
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
