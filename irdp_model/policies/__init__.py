"""Every method's policy behind one interface (`Policy`), one module per method, as LeRobot's `policies/NAME/`:

    base.py         the interface, checkpoint files, the registry keyed by `RunConfig.architecture`
    implicitrdp.py  ImplicitRDP, its ablation variants and the DP baseline (diffusion on the action chunk)
    rdp.py          the RDP baseline (diffusion on a tokenizer latent, decoded with the newest force)

Importing this package (or any module in it) registers every method, so `Policy.load` and
`policy_class` know them all.
"""

from __future__ import annotations

from irdp_model.policies.base import CHECKPOINT_FORMAT, Policy, build_model, policy_class, versions
from irdp_model.policies.implicitrdp import ImplicitRDPPolicy
from irdp_model.policies.rdp import RDPPolicy

__all__ = [
    "Policy",
    "ImplicitRDPPolicy",
    "RDPPolicy",
    "policy_class",
    "build_model",
    "versions",
    "CHECKPOINT_FORMAT",
]
