"""Closed-loop execution of a policy at 10 Hz, the public names in one place.

    runner = make_runner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=0))
    runner.reset()
    for each control step:
        target = runner.act(ObsRow(image, tcp_pos_m, tcp_quat_xyzw, wrench))   # -> Target
        send target.pos_m, target.quat_xyzw to the robot (reached by the next step)

`make_runner` asks the policy's method for its runner (`Policy.make_runner`): consistent
inference (paper Alg. 1) or a receding horizon for ImplicitRDP, its variants and the DP baseline
(irdp_model/runners.py), RDP's slow-fast loop for RDP (irdp_model/rdp_runner.py).
"""

from __future__ import annotations

from typing import Any

from irdp_model.chunk import chunk_wrench_rows
from irdp_model.inference_config import InferenceConfig
from irdp_model.runners import AttentionShare, ConsistentRunner, ObsRow, RecedingHorizonRunner, Runner, Target

__all__ = [
    "InferenceConfig",
    "ObsRow",
    "Target",
    "AttentionShare",
    "Runner",
    "ConsistentRunner",
    "RecedingHorizonRunner",
    "make_runner",
    "chunk_wrench_rows",
]


def make_runner(policy: Any, cfg: InferenceConfig | None = None) -> Runner:
    """The runner of `policy`'s method (an `irdp_model.policies.Policy`) for inference settings `cfg` (default: InferenceConfig())."""
    return policy.make_runner(cfg or InferenceConfig())
