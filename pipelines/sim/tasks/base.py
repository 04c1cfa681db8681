"""What a task provides to the environment, and the pieces every scripted teacher shares.

A task builds its bodies into the shared scene (`scene.build_mjcf`), randomizes them in place
on every reset (so the model and the Renderer are built once per environment), checks its
failure rule at every physics step and its success rule at every control step, and makes the
scripted teacher for the episode.

Variants: "nominal" is the task as it always was; "hard" draws hidden physical parameters
(`hard_ranges`, invisible to the camera) per seed from a random stream of their own. A task
made with `planning=True` is the world a blind teacher plans in: the same visible scene, every
hidden parameter at its nominal value (`nominal_hidden`), or with `plan_with="middle"` at its
expected value within the hard variant (`middle_hidden`: what a blind policy trained on the hard
variant could at best assume).
"""

from __future__ import annotations

from typing import Protocol

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from pipelines.sim.scene import build_mjcf
from pipelines.sim.types import EnvState, Observation

__all__ = ["VARIANTS", "PLAN_WITH", "Task", "Teacher", "min_jerk", "tool_quat", "force_along", "scale_body_mass"]


VARIANTS = ("nominal", "hard")
# What a blind teacher plans with: the nominal task's values, or the hard variant's expected values.
PLAN_WITH = ("nominal", "middle")


class Teacher(Protocol):
    def act(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """The next target TCP pose (pos [m], quat xyzw) from the observation (and privileged state)."""
        ...


class Task:
    name: str = ""
    summary: str = ""
    success_rule: str = ""
    failure_rule: str = ""
    max_duration_s: float = 15.0
    force_limit_n: float = 20.0  # the episode fails the moment the contact force exceeds this
    table_friction: float = 0.6
    workspace_m: tuple[np.ndarray, np.ndarray] = (np.array([-0.25, -0.25, -0.01]), np.array([0.25, 0.25, 0.25]))
    disturb_body: str | None = None  # the movable object an "object" push acts on (None: fixed, push the tool)
    hard_ranges: dict[str, tuple[float, float]] = {}  # the hard variant's hidden parameters, uniform ranges
    hard_summary: str = ""  # what the hard variant varies, in words
    nominal_hidden: dict[str, float] = {}  # the hidden parameters' nominal values (a blind teacher's plan)
    middle_hidden: dict[str, float] = {}  # their expected values within the hard variant (a stricter plan)

    def __init__(self, variant: str = "nominal", planning: bool = False, plan_with: str = "nominal") -> None:
        if plan_with not in PLAN_WITH:
            raise ValueError(f"plan_with: expected one of {', '.join(PLAN_WITH)}, got {plan_with!r}")
        self.variant, self.planning, self.plan_with = variant, planning, plan_with

    # -- model
    def bodies_xml(self) -> str:
        raise NotImplementedError

    def extra_xml(self) -> str:
        return ""

    def nominal_tcp(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def build_xml(self, image_size_wh: tuple[int, int]) -> str:
        pos, quat = self.nominal_tcp()
        return build_mjcf(self.bodies_xml(), pos, quat, image_size_wh, self.table_friction, self.extra_xml())

    # -- episode
    def randomize(
        self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator, hidden_rng: np.random.Generator
    ) -> dict[str, float]:
        """Set this episode's parameters in the model/data (after mj_resetData); returns them for the metadata.

        `rng` draws the nominal randomization (the same draws in every variant, so a seed's visible
        scene is the same), `hidden_rng` the hard variant's hidden parameters (`with_hidden`).
        """
        raise NotImplementedError

    def with_hidden(self, params: dict[str, float], hidden_rng: np.random.Generator) -> dict[str, float]:
        """`params` with the hard variant's hidden draws, or with the nominal values when planning."""
        if self.variant == "hard":
            params.update({k: float(hidden_rng.uniform(lo, hi)) for k, (lo, hi) in self.hard_ranges.items()})
        if self.planning:
            values = (
                self.nominal_hidden if self.plan_with == "nominal" else {**self.nominal_hidden, **self.middle_hidden}
            )
            params.update({k: v for k, v in values.items() if k in params})
        return params

    def initial_tcp(self, params: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """The nominal start pose shifted by the randomized `tcp_dx_m`, `tcp_dy_m`, `tcp_dz_m`."""
        pos, quat = self.nominal_tcp()
        return pos + [params["tcp_dx_m"], params["tcp_dy_m"], params["tcp_dz_m"]], quat

    def on_reset(self, env: EnvState) -> None:
        """Reset per-episode task state (called after the model is randomized and forwarded)."""

    def before_physics(self, env: EnvState) -> None:
        """Apply task forces (e.g. a detent torque) before each physics step."""

    def physics_failure(self, env: EnvState, force_n: float) -> str:
        """A failure reason at this physics step, or "": the noise-free contact force over the limit."""
        if force_n > self.force_limit_n:
            return f"contact force {force_n:.1f} N > {self.force_limit_n:g} N at t={env.t_ns / 1e9:.3f}s"
        return ""

    def evaluate(self, env: EnvState) -> tuple[bool, str]:
        """(success, reason) at the end of a control step; failures other than force limits may set reason."""
        raise NotImplementedError

    def make_teacher(self, env: EnvState) -> Teacher:
        raise NotImplementedError


def min_jerk(s: float) -> float:
    """Minimum-jerk profile 0 -> 1 for s in [0, 1] (how people move between two poses)."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def tool_quat(pitch_rad: float = 0.0, yaw_rad: float = 0.0) -> np.ndarray:
    """xyzw of a tool pointing straight down, pitched about world y (negative: tip towards +x), then yawed about z."""
    down = Rotation.from_quat([1.0, 0.0, 0.0, 0.0])
    return (Rotation.from_euler("z", yaw_rad) * Rotation.from_euler("y", pitch_rad) * down).as_quat()


def force_along(obs: Observation, direction_world: np.ndarray, last_n: int = 10) -> float:
    """Mean measured force (env on fingertip) along a world direction over the newest samples."""
    f_tcp = obs.wrench_tcp[-last_n:, :3].mean(axis=0)
    f_world = Rotation.from_quat(obs.tcp_quat_xyzw).apply(f_tcp)
    return float(f_world @ np.asarray(direction_world, float))


def scale_body_mass(
    model: mujoco.MjModel, body_id: int, mass_kg: float, nominal_mass_kg: float, nominal_inertia: np.ndarray
) -> None:
    """Set a body's mass keeping its shape: the inertia scales with the mass."""
    model.body_mass[body_id] = mass_kg
    model.body_inertia[body_id] = nominal_inertia * (mass_kg / nominal_mass_kg)
