"""The methods, one row each, keyed by `RunConfig.architecture`: the policy class (irdp_model/policies/),
its trainer (the stages `irdp-train` runs, and their checkpoint folders under OUT) and, through the
policy's `make_runner`, its closed-loop runner.

    implicitrdp  ImplicitRDPPolicy (ImplicitRDP, variants, DP)  policy_stages (irdp_model/policy_train.py)
    rdp          RDPPolicy                                       rdp_stages (irdp_model/rdp_train.py)

A new method adds a Policy subclass with its `architecture`, a trainer, and a row here.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from irdp_data.errors import ConfigError
from irdp_model.policies import ImplicitRDPPolicy, Policy, RDPPolicy
from irdp_model.policy_train import policy_stages
from irdp_model.rdp_train import RDP_FOLDERS, rdp_stages
from irdp_model.train_loop import TrainRun

__all__ = ["Method", "METHODS", "method"]


@dataclass(frozen=True)
class Method:
    """What the toolkit calls for one method."""

    policy: type[Policy]  # what `Policy.load` builds for its checkpoints
    stages: Callable[[Path, Path, Any], Iterator[TrainRun]]  # (data, out, cfg) -> the training stages, in order
    folders: tuple[str, ...]  # the stages' resumable checkpoints under OUT, the last one the policy's


METHODS: dict[str, Method] = {
    ImplicitRDPPolicy.architecture: Method(ImplicitRDPPolicy, policy_stages, ("last",)),
    RDPPolicy.architecture: Method(RDPPolicy, rdp_stages, RDP_FOLDERS),
}


def method(architecture: str) -> Method:
    """The row of `architecture` (`RunConfig.architecture`)."""
    if architecture not in METHODS:
        raise ConfigError(f"architecture: expected one of {sorted(METHODS)}, got {architecture!r}")
    return METHODS[architecture]
