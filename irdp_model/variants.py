"""The training variants of the paper's tables: overrides on top of a preset (`irdp-train --variant NAME`).

Pure data, importing nothing heavy, so that every tool's `--help` lists them without loading torch.
"""

from __future__ import annotations

from typing import Any

__all__ = ["VARIANTS"]

# Variants of the paper's tables, as overrides on top of a preset (`--variant NAME`).
VARIANTS: dict[str, dict[str, Any]] = {
    "implicitrdp": {},
    "no_ssl": {"model": {"force_input": "slow"}},
    "no_ssl_no_vrr": {"model": {"force_input": "slow"}, "window": {"aux_target": "none"}},
    "aux_none": {"window": {"aux_target": "none"}},
    "aux_force": {"window": {"aux_target": "force"}},
    "eps": {"diffusion": {"prediction": "eps"}},
    "sample": {"diffusion": {"prediction": "sample"}},
    "vpred": {"diffusion": {"prediction": "v"}},
    "rot6d": {"window": {"rotation": "6d"}},
    "absolute": {"window": {"relative_actions": False}},
    "dp": {
        "model": {"denoiser": "unet", "force_input": "none"},
        "window": {"aux_target": "none"},
        "diffusion": {"prediction": "eps"},
    },
    # RDP (Xue et al. 2025): an asymmetric tokenizer, then the DP network diffusing its latent (irdp_model/rdp.py)
    "rdp": {
        "architecture": "rdp",
        "model": {"denoiser": "unet", "force_input": "none"},
        "window": {"aux_target": "none"},
        "diffusion": {"prediction": "eps"},
    },
}
