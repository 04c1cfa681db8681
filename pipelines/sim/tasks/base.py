"""What a task provides to the environment, and the pieces every scripted teacher shares.

A task builds its bodies into the shared scene (`scene.build_mjcf`), randomizes them in place
on every reset (so the model and the Renderer are built once per environment), checks its
failure rule at every physics step and its success rule at every control step, and makes the
scripted teacher for the episode.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from pipelines.sim.scene import build_mjcf

if TYPE_CHECKING:
    from pipelines.sim.env import Observation, SimEnv

__all__ = ["Task", "Teacher", "min_jerk", "tool_quat", "force_along", "scale_body_mass"]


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
    def randomize(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> dict[str, float]:
        """Set this episode's parameters in the model/data (after mj_resetData); returns them for the metadata."""
        raise NotImplementedError

    def initial_tcp(self, params: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """The nominal start pose shifted by the randomized `tcp_dx_m`, `tcp_dy_m`, `tcp_dz_m`."""
        pos, quat = self.nominal_tcp()
        return pos + [params["tcp_dx_m"], params["tcp_dy_m"], params["tcp_dz_m"]], quat

    def on_reset(self, env: SimEnv) -> None:
        """Reset per-episode task state (called after the model is randomized and forwarded)."""

    def before_physics(self, env: SimEnv) -> None:
        """Apply task forces (e.g. a detent torque) before each physics step."""

    def physics_failure(self, env: SimEnv, force_n: float) -> str:
        """A failure reason at this physics step, or "": the noise-free contact force over the limit."""
        if force_n > self.force_limit_n:
            return f"contact force {force_n:.1f} N > {self.force_limit_n:g} N at t={env.t_ns / 1e9:.3f}s"
        return ""

    def evaluate(self, env: SimEnv) -> tuple[bool, str]:
        """(success, reason) at the end of a control step; failures other than force limits may set reason."""
        raise NotImplementedError

    def make_teacher(self, env: SimEnv) -> Teacher:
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
