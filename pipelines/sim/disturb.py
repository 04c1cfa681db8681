"""External pushes during an episode: a force on the object or on the tool, drawn per seed.

A `DisturbanceConfig` says what may happen; `draw` turns it into one `Disturbance` for an episode
(from the environment's own random stream for disturbances, so the scene, the sensor noise and
the teacher of a seed stay what they are without it). The environment applies the force through
MuJoCo's `xfrc_applied` on the body's centre of mass at every physics step of the push window
and records when it actually acted (`log()`: when, where, how hard).

Targets: "object" is the task's movable object (`Task.disturb_body`: the box, the rocker; a
task whose object is fixed pushes the tool instead); "tool" is the compliant fingertip (the TCP
itself is position-controlled and does not yield, so a push on the tool deflects its springs).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TOOL_BODY", "DisturbanceConfig", "Disturbance", "draw"]

TOOL_BODY = "finger"


@dataclass(frozen=True)
class DisturbanceConfig:
    targets: tuple[str, ...] = ("object", "tool")  # drawn uniformly among these
    force_n: tuple[float, float] = (1.0, 3.0)  # magnitude range of the push
    duration_s: tuple[float, float] = (0.1, 0.3)
    start_s: tuple[float, float] = (1.5, 4.5)  # sim time of the push's start (the contact phase of the tasks)
    vertical_share: float = 0.3  # the push direction: horizontal, tilted up or down by up to this fraction

    def __post_init__(self) -> None:
        for name in ("force_n", "duration_s", "start_s"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ValueError(f"disturbance {name}: expected 0 <= low <= high, got {lo}, {hi}")
        unknown = set(self.targets) - {"object", "tool"}
        if not self.targets or unknown:
            raise ValueError(f"disturbance targets: expected some of object, tool, got {self.targets}")


@dataclass
class Disturbance:
    target: str  # "object" or "tool"
    body: str  # the MuJoCo body pushed
    start_s: float
    duration_s: float
    force_world_n: np.ndarray  # (3,) world axes, applied at the body's centre of mass
    applied_from_s: float | None = None  # the first and last physics step it acted on (None: never)
    applied_to_s: float | None = None

    def force_at(self, t_s: float) -> np.ndarray | None:
        """The force to apply at a physics step starting at `t_s` (None outside the window); records it."""
        if not self.start_s <= t_s < self.start_s + self.duration_s:
            return None
        if self.applied_from_s is None:
            self.applied_from_s = round(t_s, 4)
        self.applied_to_s = round(t_s, 4)
        return self.force_world_n

    def log(self) -> dict:
        """When, where and how hard, for a trial's record (applied_*: null if the episode ended first)."""
        return {
            "target": self.target,
            "body": self.body,
            "start_s": round(self.start_s, 4),
            "duration_s": round(self.duration_s, 4),
            "force_n": round(float(np.linalg.norm(self.force_world_n)), 3),
            "force_world_n": [round(float(v), 3) for v in self.force_world_n],
            "applied_from_s": self.applied_from_s,
            "applied_to_s": self.applied_to_s,
        }


def draw(cfg: DisturbanceConfig, rng: np.random.Generator, object_body: str | None) -> Disturbance:
    """One push for this episode; every draw is made whatever the target, so targets do not shift the rest."""
    target = cfg.targets[int(rng.integers(len(cfg.targets)))]
    start_s, duration_s = rng.uniform(*cfg.start_s), rng.uniform(*cfg.duration_s)
    magnitude_n, yaw = rng.uniform(*cfg.force_n), rng.uniform(0.0, 2.0 * np.pi)
    tilt = rng.uniform(-cfg.vertical_share, cfg.vertical_share)
    direction = np.array([np.cos(yaw), np.sin(yaw), tilt])
    body = object_body if target == "object" and object_body else TOOL_BODY
    target = "object" if body != TOOL_BODY else "tool"
    return Disturbance(
        target, body, float(start_s), float(duration_s), magnitude_n * direction / np.linalg.norm(direction)
    )
