"""Tiny policies from real configurations (random weights) and random observation rows, for tests/eval."""

from __future__ import annotations

import os

import numpy as np
import torch

os.environ.setdefault("MUJOCO_GL", "egl")
torch.set_num_threads(1)  # shared 2-core machine: no OpenMP oversubscription

TINY = {
    "window": {"image_hw": [24, 24], "crop_hw": [20, 20], "horizon": 16, "n_obs_steps": 2},
    "model": {
        "d_model": 32,
        "n_layers": 2,
        "n_heads": 4,
        "vision_width": 16,
        "dropout": 0.0,
        "unet_dims": [32, 64],
        "time_dim": 32,
    },
    "diffusion": {"inference_steps": 4},
    "train": {"device": "cpu"},
}


def tiny_policy(variant: str = "implicitrdp", seed: int = 0, model: dict | None = None, **window: object):
    """A random-weight policy of `variant` with a normaliser covering plausible sim ranges (`model`: ModelConfig overrides)."""
    from irdp_model.config import deep_merge, resolve_config
    from irdp_model.normalizer import Normalizer
    from irdp_model.policies import policy_class
    from irdp_model.windows import action_dim, proprio_dim

    cfg = resolve_config("default", None, deep_merge(TINY, {"window": dict(window), "model": model or {}}), variant)
    method = policy_class(cfg.architecture)
    torch.manual_seed(seed)
    model = method.build_model(cfg)
    w = cfg.window
    p, a = proprio_dim(w), action_dim(w)
    stats = {
        "proprio": (np.full(p, -0.3), np.full(p, 0.3)),
        "wrench": (np.array([-5, -5, -5, -0.2, -0.2, -0.2]), np.array([5, 5, 5, 0.2, 0.2, 0.2])),
        # per chunk row, as training fits it: later rows spread wider
        "action": (
            np.outer(-0.01 * np.arange(1, w.horizon + 1), np.ones(a)),
            np.outer(0.01 * np.arange(1, w.horizon + 1), np.ones(a)),
        ),
    }
    if w.aux_target == "virtual_target":
        lo, hi = stats["action"]
        lo[:, -1], hi[:, -1] = 200.0, 10000.0  # k_adp
    # what the method's training fits itself (RDP: the tokenizer latent's range, as its stage 2 does)
    stats |= {key: (np.full(shape, -2.0), np.full(shape, 2.0)) for key, shape in method.fitted_stats(cfg).items()}
    return method(cfg, model, Normalizer(stats))


def random_rows(n: int, seed: int, image_hw: tuple[int, int] = (24, 24)):
    from scipy.spatial.transform import Rotation

    from irdp_model.inference import ObsRow

    rng = np.random.default_rng(seed)
    rows = []
    for k in range(n):
        quat = (
            Rotation.from_euler("xyz", [np.pi, 0.05 * k, 0.0]) * Rotation.from_rotvec(0.02 * rng.standard_normal(3))
        ).as_quat()
        rows.append(
            ObsRow(
                image=rng.integers(0, 255, (*image_hw, 3), dtype=np.uint8),
                tcp_pos_m=np.array([0.01 * k, 0.0, 0.1]) + 0.002 * rng.standard_normal(3),
                tcp_quat_xyzw=quat,
                wrench=np.concatenate([3.0 * rng.standard_normal(3), 0.1 * rng.standard_normal(3)]),
            )
        )
    return rows
