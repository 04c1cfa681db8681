"""hole_insert: put the fingertip into a square hole with 1 mm clearance.

The hole (11 mm square for the 10 mm fingertip, 20 mm deep) is the gap between four boxes of a
base plate (meshes would collide as convex hulls). The teacher is given the hole position as a
camera would estimate it: 4-6.5 mm off in a random direction, far more than the 0.5 mm per side
clearance: the fingertip lands on the rim or on the plate beside the hole, and contact must
guide the final correction. A straight descent at the estimate can still force the compliant
tip in, but only by pressing 5-14 N into the rim: above 8 N counts as jamming, a failure (the
teacher stays under 4 N).
"""

from __future__ import annotations

import mujoco
import numpy as np

from pipelines.sim.scene import TIP_RADIUS_M
from pipelines.sim.tasks.base import Task, force_along, min_jerk, tool_quat
from pipelines.sim.tasks.perturb import Drift
from pipelines.sim.types import EnvState, Observation

__all__ = ["HoleInsert", "HoleTeacher", "FORCE_LIMIT_N", "HOLE_WIDTH_M"]

FORCE_LIMIT_N = 8.0  # jamming the fingertip into the rim harder than this counts as a failure
HOLE_WIDTH_M = 2 * TIP_RADIUS_M + 0.001
PLATE_TOP_M = 0.02
PLATE_HALF_M = 0.04
SUCCESS_DEPTH_M = 0.010  # tip sphere centre this far below the plate top
# The hard variant: a tight hole whose bore is not where the camera sees it. The rendered plate
# stays at the visible position; the colliding bore is offset by a hidden distance in a random direction.
HARD_HOLE_WIDTH_M = 2 * TIP_RADIUS_M + 0.0004
HARD_RANGES = {
    "bore_offset_m": (0.003, 0.0055),
    "bore_offset_dir_rad": (0.0, 2 * np.pi),
    "friction": (0.3, 0.7),
}
NOMINAL_HIDDEN = {"bore_offset_m": 0.0, "estimate_error_x_m": 0.0, "estimate_error_y_m": 0.0, "friction": 0.5}
MIDDLE_HIDDEN = {"bore_offset_m": 0.0, "friction": 0.5}  # offsets in every direction: on average none


class HoleInsert(Task):
    name = "hole_insert"
    summary = "insert the fingertip into an 11 mm square hole (1 mm clearance) whose estimated position is off"
    success_rule = f"fingertip centre {SUCCESS_DEPTH_M * 1000:.0f} mm below the plate top, inside the hole"
    failure_rule = f"contact force > {FORCE_LIMIT_N:g} N at any physics step, or 12 s without success"
    force_limit_n = FORCE_LIMIT_N
    max_duration_s = 12.0
    hard_summary = (
        f"a {HARD_HOLE_WIDTH_M * 1000:.1f} mm hole (0.2 mm clearance a side) whose bore lies 3-5.5 mm from where "
        "the camera sees it (the rendered plate does not move), fingertip friction: the bore must be found by touch"
    )
    hard_ranges = HARD_RANGES
    nominal_hidden = NOMINAL_HIDDEN
    middle_hidden = MIDDLE_HIDDEN

    @property
    def hole_width_m(self) -> float:
        return HARD_HOLE_WIDTH_M if self.variant == "hard" else HOLE_WIDTH_M

    def bodies_xml(self) -> str:
        if self.variant == "hard":  # colliding plate unseen (alpha 0), the seen plate without collisions
            return self._plate_xml("plate", 'rgba="0.35 0.55 0.35 0"', False) + self._plate_xml(
                "plate_visual", 'rgba="0.35 0.55 0.35 1" contype="0" conaffinity="0"', True
            )
        return self._plate_xml("plate", 'rgba="0.35 0.55 0.35 1"', True)

    def _plate_xml(self, body: str, look: str, floor: bool) -> str:
        a, g, t = PLATE_HALF_M, self.hole_width_m / 2, PLATE_TOP_M / 2
        # Four boxes around the hole: two long ones (x sides) and two short ones (y sides).
        side = (a - g) / 2
        parts = [
            (g + side, 0.0, side, a),
            (-(g + side), 0.0, side, a),
            (0.0, g + side, g, side),
            (0.0, -(g + side), g, side),
        ]
        geoms = "\n".join(
            f'      <geom name="{body}{i}" type="box" pos="{x:.6f} {y:.6f} {t}" size="{sx:.6f} {sy:.6f} {t}" {look}/>'
            for i, (x, y, sx, sy) in enumerate(parts)
        )
        hole_floor = f"""
      <geom name="hole_floor" type="box" pos="0 0 0.0005" size="{g} {g} 0.0005" rgba="0.05 0.05 0.05 1"
            contype="0" conaffinity="0"/>"""
        return f"""
    <body name="{body}" pos="0 0 0">
{geoms}{hole_floor if floor else ""}
    </body>"""

    def nominal_tcp(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([0.0, 0.0, 0.09]), tool_quat()

    def randomize(
        self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator, hidden_rng: np.random.Generator
    ) -> dict[str, float]:
        err_dir = rng.uniform(0, 2 * np.pi)
        err = rng.uniform(0.004, 0.0065)
        p = {
            "hole_x_m": rng.uniform(-0.02, 0.02),
            "hole_y_m": rng.uniform(-0.02, 0.02),
            "estimate_error_x_m": err * np.cos(err_dir),
            "estimate_error_y_m": err * np.sin(err_dir),
            "friction": rng.uniform(0.3, 0.7),
            "tcp_dx_m": rng.uniform(-0.03, 0.03),
            "tcp_dy_m": rng.uniform(-0.03, 0.03),
            "tcp_dz_m": rng.uniform(-0.01, 0.02),
        }
        p = self.with_hidden(p, hidden_rng)
        if self.variant == "hard":  # hole_x/y_m: the bore; the camera (and the teacher's estimate) sees it off
            seen = np.array([p["hole_x_m"], p["hole_y_m"]])
            off = p["bore_offset_m"] * np.array([np.cos(p["bore_offset_dir_rad"]), np.sin(p["bore_offset_dir_rad"])])
            p["hole_x_m"], p["hole_y_m"] = seen + off
            p["estimate_error_x_m"], p["estimate_error_y_m"] = -off
            model.body_pos[model.body("plate_visual").id] = [*seen, 0.0]
        model.body_pos[model.body("plate").id] = [p["hole_x_m"], p["hole_y_m"], 0.0]
        model.geom_friction[model.geom("tip").id, 0] = p["friction"]
        return p

    def tip_pos(self, env: EnvState) -> np.ndarray:
        return env.data.xpos[env.model.body("finger").id].copy()

    def evaluate(self, env: EnvState) -> tuple[bool, str]:
        tip = self.tip_pos(env)
        hole = np.array([env.params["hole_x_m"], env.params["hole_y_m"]])
        inside = bool(np.all(np.abs(tip[:2] - hole) < self.hole_width_m / 2))
        if inside and tip[2] < PLATE_TOP_M - SUCCESS_DEPTH_M:
            return True, f"inserted {1000 * (PLATE_TOP_M - tip[2]):.0f} mm"
        return False, ""

    def make_teacher(self, env: EnvState) -> HoleTeacher:
        return HoleTeacher(self, env)


class HoleTeacher:
    """Go over the estimated hole, come down until touching, then tap around until the tip drops in.

    At each touch the teacher reads the sideways force: on the rim it tilts towards the hole, so
    the next touch moves that way; on the flat plate there is none, so the next touch follows a
    growing spiral around the estimate. Between touches it lifts 3 mm (no sliding friction to
    mislead it). Once the tip has dropped below the rim it pushes down.
    """

    def __init__(self, task: HoleInsert, env) -> None:
        rng = env.teacher_rng
        self.task, self.env = task, env
        p = env.params
        self.estimate = np.array([p["hole_x_m"] + p["estimate_error_x_m"], p["hole_y_m"] + p["estimate_error_y_m"]])
        self.approach_s = rng.uniform(1.8, 2.6)
        self.hover_m = rng.uniform(0.012, 0.02)
        self.descend_m_s = rng.uniform(0.012, 0.018)
        self.gain_m_per_n = rng.uniform(0.0015, 0.0025)  # sideways step per newton of rim force
        self.spiral_pitch_m = rng.uniform(0.0012, 0.0018)  # radius growth per turn
        self.theta = rng.uniform(0, 2 * np.pi)
        self.quat = tool_quat()
        self.start = env.last_obs.tcp_pos_m.copy()
        self.phase, self.t_phase = "approach", 0.0
        self.xy = self.estimate.copy()
        self.center = self.estimate.copy()
        self.turns = 0.0
        self.z_cmd = 0.0
        self.z_touch = 0.0
        self.n_touch = 0
        self._init_drifts(env)

    def _init_drifts(self, env) -> None:
        """Injected errors (off unless env.teacher_perturb.prob > 0); every draw is made either way.

        - press_on: at its first or second touch the teacher does not stop at 1 N but keeps coming
          down at its descent speed (up to 0.5 s, 6-9 mm through the fingertip spring), feels the
          force pass 2.5-3.5 N (the limit is 8 N), backs off over 0.3 s and goes on tapping.
        - touch_off: the approach ends 3-6 mm further off (random horizontal direction), so the
          first touch lands up to 12.5 mm from the hole (the learned policies' 90th percentile is
          11 mm); the teacher feels the touch (1 N) and moves back over 0.3-0.5 s while it lifts
          and shifts to its next touch point. If the tip drops into the hole first, it keeps
          that position.
        """
        cfg, rng = env.teacher_perturb, env.perturb_rng
        on = rng.random(1) < cfg.prob
        grow_s = 0.5
        press = Drift(
            "press_on",
            np.array([0.0, 0.0, -1.0]),
            cfg.scale * self.descend_m_s * grow_s,
            grow_s=grow_s,
            see_s=0.0,
            back_s=0.3,
            feel_n=rng.uniform(2.5, 3.5),
        )
        self.press_touch = int(rng.integers(1, 3))
        on = np.concatenate([on, rng.random(1) < cfg.prob])  # drawn after press_on's draws
        off_dir = rng.uniform(0, 2 * np.pi)
        off = Drift(
            "touch_off",
            np.array([np.cos(off_dir), np.sin(off_dir), 0.0]),
            cfg.scale * rng.uniform(0.003, 0.006),
            grow_s=self.approach_s,
            see_s=np.inf,
            back_s=rng.uniform(0.3, 0.5),
            feel_n=1.0,
        )
        self.drifts = {d.kind: d for d, o in zip((press, off), on, strict=True) if o and cfg.wants(d.kind)}
        self._drift_logs = env.injected
        self._drift_logs += [d.log() for d in self.drifts.values()]

    def _offset(self, obs: Observation, f_up: float, inside: bool) -> np.ndarray:
        t_s = obs.t_ns / 1e9
        off = self.drifts.get("touch_off")
        if off is not None:
            off.trigger(t_s)  # grows over the approach
            if inside and off.active:  # dropped in while off: that is where the hole is
                self.xy = self.xy + off.settle(t_s)[:2]
        out = np.zeros(3)
        for i, d in enumerate(self.drifts.values()):
            out += d.update(t_s, 0.1, f_up)
            self._drift_logs[i] = d.log()
        return out

    def _next_touch(self, f_xy: np.ndarray) -> np.ndarray:
        if np.linalg.norm(f_xy) > 0.3:  # on the rim: step towards the hole
            self.center = self.xy + np.clip(self.gain_m_per_n * f_xy, -0.0025, 0.0025)
            self.turns = 0.0
            return self.center.copy()
        self.turns += 1.0 / 6.0  # flat plate: next point of a spiral around where it last felt the rim
        self.theta += np.pi / 3.0
        r = self.spiral_pitch_m * (1.0 + 6.0 * self.turns) / 2.0
        return self.center + r * np.array([np.cos(self.theta), np.sin(self.theta)])

    def act(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        dt = 0.1
        self.t_phase += dt
        f_up = force_along(obs, np.array([0.0, 0.0, 1.0]))
        inside = self.task.tip_pos(self.env)[2] < PLATE_TOP_M - 0.001  # felt the tip drop in
        if self.phase == "approach":
            goal = np.array([*self.estimate, PLATE_TOP_M + TIP_RADIUS_M + self.hover_m])
            cmd = self.start + min_jerk(self.t_phase / self.approach_s) * (goal - self.start)
            if self.t_phase >= self.approach_s:
                self.phase, self.t_phase, self.z_cmd = "descend", 0.0, goal[2]
            return cmd + self._offset(obs, f_up, inside), self.quat
        if inside or self.phase == "insert":
            self.phase = "insert"
            self.z_cmd = max(self.z_cmd - self.descend_m_s * dt, PLATE_TOP_M - 0.016)
        elif self.phase == "descend" or self.phase == "press_on":
            press = self.drifts.get("press_on")
            if self.phase == "descend":
                self.z_cmd -= self.descend_m_s * dt
                if f_up > 1.0:
                    self.n_touch += 1
                    if press is not None and self.n_touch == self.press_touch:
                        press.trigger(obs.t_ns / 1e9)
                        self.phase = "press_on"
            touched = f_up > 1.0 and self.phase == "descend"
            if self.phase == "press_on" and press.state != "growing":
                self.phase, touched = "descend", True  # felt it pressing too hard: back off, then as after any touch
            if touched:
                f_xy = np.array(
                    [force_along(obs, np.array([1.0, 0.0, 0.0])), force_along(obs, np.array([0.0, 1.0, 0.0]))]
                )
                self.z_touch, self.next_xy = self.z_cmd, self._next_touch(f_xy)
                self.phase, self.t_phase = "lift", 0.0
        elif self.phase == "lift":
            self.z_cmd = self.z_touch + 0.003
            self.phase = "shift"
        else:  # shift over to the next touch point, then come down again
            self.xy = self.next_xy
            self.phase = "descend"
        offset = self._offset(obs, f_up, inside)  # first: it may move self.xy
        return np.array([self.xy[0], self.xy[1], self.z_cmd]) + offset, self.quat
