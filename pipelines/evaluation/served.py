"""A running irdp-serve in the place of an in-process runner (the robot's path through `PolicyClient`)."""

from __future__ import annotations

from typing import Any

from irdp_data.errors import ConfigError
from irdp_model.inference_config import InferenceConfig

__all__ = ["ServedRunner", "connect"]


class ServedRunner:
    """reset / act / attention of a runner, answered by the server's own runner."""

    def __init__(self, client: Any) -> None:
        self.client = client
        self.info = client.hello()
        self.use_images = bool(self.info["policy"]["use_images"])
        self.attention: list[Any] = []  # the server does not send attention

    def reset(self, seed: int | None = None) -> None:
        self.client.reset(seed)

    def act(self, row: Any) -> Any:
        return self.client.act(row)


def connect(server: str, inference: InferenceConfig, timeout_s: float) -> tuple[ServedRunner, dict[str, Any]]:
    """(runner, the policy's facts) of the irdp-serve at `server`, whose inference settings must be this run's."""
    from irdp_model.client import PolicyClient

    if inference.fast_path != "none":
        raise ConfigError("--fast-path: not with --server (the server's runner runs the policy)")
    runner = ServedRunner(PolicyClient(server, timeout_s=timeout_s))
    info = runner.info
    inf = info["inference"]
    mine = {k: getattr(inference, k) for k in ("mode", "exec_horizon", "latency_steps")}
    theirs = {k: inf[k] for k in mine}
    if mine != theirs:
        raise ConfigError(
            f"--server: the server runs {theirs}, this evaluation asks for {mine}; restart irdp-serve with the same settings"
        )
    p = info["policy"]
    return runner, {
        "wrench_key": p["wrench_key"],
        "variant": p["variant"],
        "step": p["step"],
        "mode": inf["loop"],
        "checkpoint": info["checkpoint"],
        "server": server,
    }
