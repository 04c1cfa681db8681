"""The policy's public names in one place (`from irdp_model.policy import Policy`); the classes
live in irdp_model/policies/ (one module per method) and irdp_model/chunk.py."""

from __future__ import annotations

from irdp_model.chunk import ActionChunk, chunk_wrench_rows
from irdp_model.policies import (
    CHECKPOINT_FORMAT,
    ImplicitRDPPolicy,
    Policy,
    RDPPolicy,
    build_model,
    policy_class,
    versions,
)

__all__ = [
    "Policy",
    "ImplicitRDPPolicy",
    "RDPPolicy",
    "ActionChunk",
    "policy_class",
    "build_model",
    "chunk_wrench_rows",
    "versions",
    "CHECKPOINT_FORMAT",
]
