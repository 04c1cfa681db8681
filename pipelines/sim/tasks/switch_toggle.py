"""switch_toggle: press a rocker switch that snaps over only once a force threshold is passed.

The rocker sits on a housing; its -x end is raised (OFF). A detent holds it with a stiff spring
until the press torque passes a per-episode threshold (4.5-9 N at the press point); then it
releases and snaps to ON (+x end raised, the red marker end goes down). Before the snap the
rocker moves by ~1 deg: triggered and untriggered switches look almost the same.

The hard variant's switch is also fragile: a rated actuation force with a small over-travel
allowance. Once the detent has given, pressing the latched rocker harder than the force that
snapped it plus `OVERPRESS_MARGIN_N` damages it (a failure). With the detent drawn from a wide
range, a press planned for one switch either stops short of a stiffer detent or, after a weaker
one snaps, drives on into the end stop past its allowance: the window is on both sides.
"""

from __future__ import annotations

import mujoco
import numpy as np

from pipelines.sim.tasks.base import Task, force_along, min_jerk, tool_quat
from pipelines.sim.tasks.perturb import Drift, drift_dir
from pipelines.sim.types import EnvState, Observation

__all__ = ["SwitchToggle", "SwitchTeacher", "FORCE_LIMIT_N"]

FORCE_LIMIT_N = 20.0
ROCKER_ANGLE_RAD = 0.2  # OFF at +0.2, ON at -0.2
PRESS_ARM_M = 0.016  # press point from the hinge along the rocker
DETENT_STIFFNESS_NM_PER_RAD = 5.0
SNAP_TORQUE_NM = 0.04
HOUSING_TOP_M = 0.03
HINGE_Z_M = HOUSING_TOP_M + 0.002
# The hard variant's hidden parameters (uniform per seed), and the nominal values a blind teacher plans with.
HARD_RANGES = {
    "threshold_n": (2.0, 14.0),
    "detent_stiffness_nm_per_rad": (2.5, 8.0),
}
NOMINAL_HIDDEN = {"threshold_n": 6.75, "detent_stiffness_nm_per_rad": DETENT_STIFFNESS_NM_PER_RAD}
MIDDLE_HIDDEN = {k: (lo + hi) / 2 for k, (lo, hi) in HARD_RANGES.items()}
OVERPRESS_MARGIN_N = 2.0  # hard variant: how far past its snap force the latched switch may be pressed
OVERPRESS_FEEL_N = (9.0, 12.0)  # an over-pressing teacher lets off once it feels this much (nominal task)
# hard variant: it lets off once the force comes back to the snap it felt (0.3-0.8 N under it): the absolute
# 9-12 N would break a weak switch. The same draw is mapped onto this range, so the random streams stay.
OVERPRESS_FEEL_FROM_SNAP_N = (-0.8, -0.3)


class SwitchToggle(Task):
    name = "switch_toggle"
    summary = "press a rocker switch until its detent gives (4.5-9 N, varies per episode), then lift off"
    success_rule = "switch ON (rocker past -0.15 rad) and the fingertip lifted off (no contact, 1 cm above the rocker)"
    failure_rule = f"contact force > {FORCE_LIMIT_N:g} N at any physics step, or 10 s without success"
    force_limit_n = FORCE_LIMIT_N
    max_duration_s = 10.0
    disturb_body = "rocker"
    hard_summary = (
        "detent threshold 2-14 N and detent stiffness (the travel before it gives) drawn per seed, and the "
        f"switch breaks when pressed more than {OVERPRESS_MARGIN_N:g} N past the force that snapped it: "
        "a press planned for one switch stops short of a stiffer detent or over-presses a weaker one"
    )
    hard_ranges = HARD_RANGES
    nominal_hidden = NOMINAL_HIDDEN
    middle_hidden = MIDDLE_HIDDEN

    def bodies_xml(self) -> str:
        return f"""
    <body name="housing" pos="0 0 {HOUSING_TOP_M / 2}">
      <geom name="housing" type="box" size="0.03 0.022 {HOUSING_TOP_M / 2}" rgba="0.2 0.2 0.22 1"/>
      <body name="rocker" pos="0 0 {HINGE_Z_M - HOUSING_TOP_M / 2}">
        <joint name="rocker" type="hinge" axis="0 1 0" range="{-ROCKER_ANGLE_RAD} {ROCKER_ANGLE_RAD}"
               damping="0.05" armature="0.001"/>
        <geom name="rocker" type="box" pos="0 0 0.004" size="0.024 0.015 0.004" mass="0.01" rgba="0.9 0.9 0.88 1"/>
        <geom name="rocker_mark" type="box" pos="0.016 0 0.0085" size="0.007 0.012 0.0006" rgba="0.85 0.1 0.1 1"
              contype="0" conaffinity="0" mass="0"/>
      </body>
    </body>"""

    def extra_xml(self) -> str:
        return '<contact><exclude body1="housing" body2="rocker"/></contact>'

    def nominal_tcp(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-0.03, 0.0, 0.09]), tool_quat()

    def randomize(
        self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator, hidden_rng: np.random.Generator
    ) -> dict[str, float]:
        p = {
            "threshold_n": rng.uniform(4.5, 9.0),
            "switch_x_m": rng.uniform(-0.015, 0.025),
            "switch_y_m": rng.uniform(-0.02, 0.02),
            "tcp_dx_m": rng.uniform(-0.02, 0.02),
            "tcp_dy_m": rng.uniform(-0.02, 0.02),
            "tcp_dz_m": rng.uniform(-0.01, 0.02),
        }
        p = self.with_hidden(p, hidden_rng)
        model.body_pos[model.body("housing").id] = [p["switch_x_m"], p["switch_y_m"], HOUSING_TOP_M / 2]
        data.qpos[model.jnt_qposadr[model.joint("rocker").id]] = ROCKER_ANGLE_RAD
        return p

    def on_reset(self, env: EnvState) -> None:
        self.triggered = False
        self._qadr = env.model.jnt_qposadr[env.model.joint("rocker").id]
        self._dof = env.model.jnt_dofadr[env.model.joint("rocker").id]
        self._hold_nm = env.params["threshold_n"] * PRESS_ARM_M
        self._detent_k = env.params.get("detent_stiffness_nm_per_rad", DETENT_STIFFNESS_NM_PER_RAD)
        self.snap_force_n = 0.0  # the largest contact force before the detent gave (what it took to snap it)

    def angle_rad(self, env: EnvState) -> float:
        return float(env.data.qpos[self._qadr])

    def before_physics(self, env: EnvState) -> None:
        q = self.angle_rad(env)
        if not self.triggered:
            torque = -self._detent_k * (q - ROCKER_ANGLE_RAD)
            if abs(torque) > self._hold_nm:
                self.triggered = True  # the detent gives: from now on it snaps to ON and stays there
        if self.triggered:
            torque = -SNAP_TORQUE_NM
        env.data.qfrc_applied[self._dof] = torque

    def physics_failure(self, env: EnvState, force_n: float) -> str:
        """The force limit; in the hard variant also pressing the latched switch past its allowance."""
        reason = super().physics_failure(env, force_n)
        if reason or self.variant != "hard":
            return reason
        if not self.triggered:
            self.snap_force_n = max(self.snap_force_n, force_n)
        elif force_n > self.snap_force_n + OVERPRESS_MARGIN_N:
            return (
                f"switch over-pressed: {force_n:.1f} N > snap {self.snap_force_n:.1f} N + {OVERPRESS_MARGIN_N:g} N"
                f" at t={env.t_ns / 1e9:.3f}s"
            )
        return ""

    def press_point(self, env: EnvState) -> np.ndarray:
        """World position on the rocker's raised (OFF) end where a finger presses."""
        b = env.model.body("rocker").id
        return env.data.xpos[b] + env.data.xmat[b].reshape(3, 3) @ np.array([-PRESS_ARM_M, 0.0, 0.008])

    def evaluate(self, env: EnvState) -> tuple[bool, str]:
        if self.angle_rad(env) > -0.15:
            return False, ""
        tip_z = env.data.xpos[env.model.body("finger").id][2]
        lifted = np.linalg.norm(env.true_wrench_world()[:3]) < 0.2 and tip_z > HINGE_Z_M + 0.02
        return (True, "switch on, finger lifted") if lifted else (False, "")

    def make_teacher(self, env: EnvState) -> SwitchTeacher:
        return SwitchTeacher(self, env)


class SwitchTeacher:
    """Hover over the raised end, come down, press harder and harder until the switch gives, lift off.

    The press is a ramp of the commanded depth (the fingertip spring turns it into a force ramp);
    the teacher feels the snap (the force drops) or hears the click (privileged angle), and waits
    a moment before lifting.
    """

    def __init__(self, task: SwitchToggle, env: EnvState) -> None:
        rng = env.teacher_rng
        self.task, self.env = task, env
        self.hover_m = rng.uniform(0.015, 0.025)
        self.approach_s = rng.uniform(1.6, 2.4)
        self.descend_m_s = rng.uniform(0.012, 0.02)
        self.press_rate_m_s = rng.uniform(0.008, 0.014)  # ~5-8 N/s through the fingertip spring
        self.offset = rng.uniform(-0.002, 0.002, 2)
        self.hold_s = rng.uniform(0.3, 0.6)
        self.quat = tool_quat()
        self.start = env.last_obs.tcp_pos_m.copy()
        self.phase, self.t_phase = "approach", 0.0
        self.z_cmd = 0.0
        self.peak_n = 0.0
        self._init_drifts(env)

    def _init_drifts(self, env: EnvState) -> None:
        """Injected errors (off unless env.teacher_perturb.prob > 0); every draw is made either way.

        - misplaced: the approach ends 5-10 mm off the press point (random horizontal direction),
          so the teacher presses in the wrong place; it feels the force pass 10.5-12.5 N without
          the switch giving, or sees it 0.4-0.8 s into the press, lifts 8 mm while moving back
          over the press point (0.5 s), and comes down again.
        - overpress: after the snap the teacher keeps pressing down at its press rate, feels the
          force pass 9-12 N (hard variant: come back to 0.3-0.8 N under the snap it felt; or sees
          it after 1 s) and lets off as it lifts.
        """
        cfg, rng = env.teacher_perturb, env.perturb_rng
        on = rng.random(2) < cfg.prob
        off = Drift(
            "misplaced",
            drift_dir(rng),
            cfg.scale * rng.uniform(0.005, 0.010),
            grow_s=self.approach_s,
            see_s=rng.uniform(0.4, 0.8),
            back_s=0.5,
            feel_n=rng.uniform(10.5, 12.5),
        )
        over_s = 1.0
        over = Drift(
            "overpress",
            np.array([0.0, 0.0, -1.0]),
            cfg.scale * self.press_rate_m_s * over_s,
            grow_s=over_s,
            see_s=0.0,
            back_s=0.4,
            feel_n=rng.uniform(*OVERPRESS_FEEL_N),
        )
        self.drifts = {d.kind: d for d, flag in zip((off, over), on, strict=True) if flag and cfg.wants(d.kind)}
        self._drift_logs = env.injected
        self._drift_logs += [d.log() for d in self.drifts.values()]
        self._misplaced_pressing = False

    def _feel_from_snap(self, feel_n: float) -> float:
        """The hard variant's let-off force: the nominal draw mapped onto the felt snap's neighbourhood."""
        (a, b), (lo, hi) = OVERPRESS_FEEL_N, OVERPRESS_FEEL_FROM_SNAP_N
        return self.peak_n + lo + (feel_n - a) / (b - a) * (hi - lo)

    def _offset(self, obs: Observation, f_up: float) -> np.ndarray:
        """The sum of the injected offsets for this period (zero without drifts)."""
        out = np.zeros(3)
        t_s = obs.t_ns / 1e9
        for i, d in enumerate(self.drifts.values()):
            if d.kind == "misplaced":
                d.trigger(t_s)
                if self.phase in ("hold", "lift") and d.state == "growing":
                    out += d.offset()  # it snapped all the same: nothing to correct
                    continue
                if self.phase in ("approach", "descend"):
                    d.t_s = min(d.t_s, d.grow_s - 0.1)  # grows over the approach; seen only once pressing
            elif self.phase == "hold":
                if d.state == "armed" and self.task.variant == "hard":
                    d.feel_n = self._feel_from_snap(d.feel_n)
                d.trigger(t_s)
            out += d.update(t_s, 0.1, f_up if self.phase != "approach" else 0.0)
            self._drift_logs[i] = d.log()
        return out

    def act(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        dt = 0.1
        self.t_phase += dt
        if self.phase == "approach":
            press = self.task.press_point(self.env)
            goal = press + np.array([self.offset[0], self.offset[1], 0.005 + self.hover_m])
            cmd = self.start + min_jerk(self.t_phase / self.approach_s) * (goal - self.start)
            if self.t_phase >= self.approach_s:
                self.phase, self.t_phase = "descend", 0.0
                self.press_xy, self.z_cmd = press.copy(), goal[2]
            return cmd + self._offset(obs, 0.0), self.quat
        f_up = force_along(obs, np.array([0.0, 0.0, 1.0]))
        xy = np.array([self.press_xy[0] + self.offset[0], self.press_xy[1] + self.offset[1]])
        if self.phase == "descend":
            self.z_cmd -= self.descend_m_s * dt
            if f_up > 0.8:
                self.phase, self.t_phase = "press", 0.0
        elif self.phase == "press":
            self.z_cmd -= self.press_rate_m_s * dt
            self.peak_n = max(self.peak_n, f_up)
            # The snap: the force gives way under the finger and the switch clicks (privileged angle).
            if (self.peak_n > 2.0 and f_up < self.peak_n - 1.5) or self.task.angle_rad(self.env) < -0.1:
                self.phase, self.t_phase = "hold", 0.0
        elif self.phase == "hold":
            over = self.drifts.get("overpress")
            if self.t_phase >= self.hold_s and (over is None or over.state not in ("armed", "growing")):
                self.phase, self.t_phase = "lift", 0.0
                self.lift_from = self.z_cmd
        elif self.phase == "replace":  # pressed in the wrong place: lift while moving back over the press point
            self.z_cmd = self.replace_from + min_jerk(self.t_phase / 0.5) * 0.008
            if self.t_phase >= 0.5:
                self.phase, self.t_phase, self.peak_n = "descend", 0.0, 0.0
        else:
            self.z_cmd = self.lift_from + min_jerk(self.t_phase / 0.8) * 0.05
        offset = self._offset(obs, f_up)
        mis = self.drifts.get("misplaced")
        if mis is not None and self.phase == "press" and mis.state == "back":
            self.phase, self.t_phase, self.replace_from = "replace", 0.0, self.z_cmd
        return np.array([xy[0], xy[1], self.z_cmd]) + offset, self.quat
