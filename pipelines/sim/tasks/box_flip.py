"""box_flip: push a thin box against a fixture until it pivots from flat to upright.

The box's front bottom edge sits in the fixture's slot (a hinge about that edge, with a
randomized friction torque). Pushed horizontally at its back face, it pivots once the push
torque beats its weight and the slot friction (m g L/2 + tau_f), both randomized and invisible,
so how hard to push must be felt (the teacher's peak force is 6.8-8.2 N). Past ~75 deg gravity
stands it up against the fixture's stop at 95 deg.

Physics note: a free box pivoting on a low stop bar crept through soft contacts and stuck on
friction in MuJoCo; the slot hinge gives the same task (same forces, same motion) reliably.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from pipelines.sim.scene import TIP_RADIUS_M
from pipelines.sim.tasks.base import Task, force_along, min_jerk, scale_body_mass, tool_quat
from pipelines.sim.tasks.perturb import Drift, PerturbConfig, Wobble
from pipelines.sim.types import EnvState, Observation

__all__ = ["BoxFlip", "BoxFlipTeacher", "FORCE_LIMIT_N"]

FORCE_LIMIT_N = 14.0
BOX_HALF_M = (0.05, 0.035, 0.015)  # a phone box: 10 x 7 x 3 cm
NOMINAL_MASS_KG = 0.15
FIXTURE_X_M = 0.06  # the slot: where the front bottom edge (the hinge axis) sits
FIXTURE_HEIGHT_M = 0.006
TIP_FRICTION = 0.15
MAX_PUSH_N = 11.0  # the teacher's ceiling when a box does not give
HARD_MAX_PUSH_N = 12.5  # the same for the hard variant's heavier boxes (still 1.5 N under the limit)
HARD_LEAD_SCALE = 0.3
PITCH_RAD = -np.deg2rad(55.0)  # the tool points +x, 35 deg below horizontal
# The hard variant's hidden parameters (uniform per seed), and the nominal values a blind teacher plans with.
HARD_RANGES = {
    "box_mass_kg": (0.26, 0.40),
    "slot_friction_nm": (0.01, 0.04),
    "tip_friction": (0.07, 0.10),
    "contact_timeconst_s": (0.005, 0.03),  # fingertip-box contact softness (MuJoCo solref time constant)
}
NOMINAL_HIDDEN = {
    "box_mass_kg": 0.115,
    "slot_friction_nm": 0.0225,
    "tip_friction": TIP_FRICTION,
    "contact_timeconst_s": 0.005,
}
MIDDLE_HIDDEN = {k: (lo + hi) / 2 for k, (lo, hi) in HARD_RANGES.items()}


class BoxFlip(Task):
    name = "box_flip"
    summary = "push a thin box against a fixture until it pivots upright, gently (~8 N)"
    success_rule = "box tilted 80-100 deg (standing on its end), nearly still (< 0.3 rad/s), fingertip not touching"
    failure_rule = f"contact force > {FORCE_LIMIT_N:g} N at any physics step, or 15 s without success"
    force_limit_n = FORCE_LIMIT_N
    max_duration_s = 15.0
    disturb_body = "box"
    hard_summary = (
        "a heavier, more slippery box (0.26-0.40 kg) with hidden slot friction and contact softness: "
        "the push that tips a nominal box does not tip it, and how hard to push must be felt"
    )
    hard_ranges = HARD_RANGES
    nominal_hidden = NOMINAL_HIDDEN
    middle_hidden = MIDDLE_HIDDEN

    def bodies_xml(self) -> str:
        hx, hy, hz = BOX_HALF_M
        fh = FIXTURE_HEIGHT_M
        return f"""
    <body name="fixture" pos="{FIXTURE_X_M + 2 * hz + 0.01} 0 {fh / 2}">
      <geom name="fixture" type="box" size="0.008 0.08 {fh / 2}" rgba="0.55 0.1 0.1 1" contype="0" conaffinity="0"/>
      <geom name="fixture_stop" type="box" pos="0.004 0 {fh / 2 + 0.03}" size="0.004 0.08 0.03"
            rgba="0.55 0.1 0.1 1" contype="0" conaffinity="0"/>
    </body>
    <body name="box" pos="{FIXTURE_X_M} 0 0">
      <joint name="box" type="hinge" axis="0 1 0" range="0 {np.deg2rad(95.0):.4f}" damping="0.002"/>
      <geom name="box" type="box" pos="{-hx} 0 {hz}" size="{hx} {hy} {hz}" mass="{NOMINAL_MASS_KG}"
            rgba="0.15 0.45 0.85 1" contype="0"/>
      <geom name="box_label" type="box" pos="{-hx} 0 {2 * hz}" size="{hx * 0.6} {hy * 0.6} 0.0005"
            rgba="0.95 0.95 0.95 1" contype="0" conaffinity="0" mass="0"/>
    </body>"""

    def nominal_tcp(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([-0.1, 0.0, 0.07]), tool_quat(PITCH_RAD)

    def randomize(
        self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator, hidden_rng: np.random.Generator
    ) -> dict[str, float]:
        box = model.body("box").id
        if not hasattr(self, "_inertia0"):
            self._inertia0 = model.body_inertia[box].copy()
        p = {
            "box_mass_kg": rng.uniform(0.08, 0.15),
            "slot_friction_nm": rng.uniform(0.01, 0.035),
            "box_y_m": rng.uniform(-0.012, 0.012),
            "box_yaw_rad": rng.uniform(-0.06, 0.06),
            "tcp_dx_m": rng.uniform(-0.015, 0.015),
            "tcp_dy_m": rng.uniform(-0.015, 0.015),
            "tcp_dz_m": rng.uniform(-0.01, 0.015),
        }
        p = self.with_hidden(p, hidden_rng)
        scale_body_mass(model, box, p["box_mass_kg"], NOMINAL_MASS_KG, self._inertia0)
        model.dof_frictionloss[model.jnt_dofadr[model.joint("box").id]] = p["slot_friction_nm"]
        tip = model.geom("tip").id
        model.geom_friction[tip, 0] = p.get("tip_friction", TIP_FRICTION)  # cardboard is slippery
        if "contact_timeconst_s" in p:  # the fingertip has contact priority: its solref is the contact's
            model.geom_solref[tip] = [p["contact_timeconst_s"], 1.0]
        model.body_pos[box] = [FIXTURE_X_M, p["box_y_m"], 0.0]
        model.body_quat[box] = np.roll(Rotation.from_euler("z", p["box_yaw_rad"]).as_quat(), 1)
        return p

    # -- state
    def box_pose(self, env: EnvState) -> tuple[np.ndarray, np.ndarray]:
        b = env.model.body("box").id
        return env.data.xpos[b].copy(), env.data.xmat[b].reshape(3, 3).copy()

    def tilt_rad(self, env: EnvState) -> float:
        """Rotation of the box about its front edge: 0 flat, pi/2 standing on its front end."""
        return float(env.data.qpos[env.model.jnt_qposadr[env.model.joint("box").id]])

    def evaluate(self, env: EnvState) -> tuple[bool, str]:
        tilt = self.tilt_rad(env)
        ang_vel = abs(float(env.data.qvel[env.model.jnt_dofadr[env.model.joint("box").id]]))
        touching = np.linalg.norm(env.true_wrench_world()[:3]) > 0.2
        if np.deg2rad(80.0) <= tilt <= np.deg2rad(100.0) and ang_vel < 0.3 and not touching:
            return True, f"box upright ({np.rad2deg(tilt):.0f} deg)"
        return False, ""

    def make_teacher(self, env: EnvState) -> BoxFlipTeacher:
        return BoxFlipTeacher(self, env)


class BoxFlipTeacher:
    """Approach the back face, push until the target force, follow the face as the box pivots, let go.

    The push point is the back face of the box (privileged pose), offset along its inward normal
    by a depth `d` that a force loop integrates: d grows at the approach speed in free space and
    settles where the fingertip spring gives the target force.
    """

    def __init__(self, task: BoxFlip, env: EnvState) -> None:
        rng = env.teacher_rng
        self.task, self.env = task, env
        self.force_n = rng.uniform(7.2, 8.6)  # human-like: a gentle push, not the same every time
        self.approach_s = rng.uniform(1.8, 2.6)
        self.push_height_m = rng.uniform(0.009, 0.012)  # below the top edge of the back face
        self.lateral_m = rng.uniform(-0.006, 0.006)
        self.release_tilt = np.deg2rad(rng.uniform(68.0, 74.0))
        self.speed_m_s = rng.uniform(0.02, 0.03)
        self.lead_m = rng.uniform(0.003, 0.005)
        self.gain_m_s_per_n = 0.006
        self.max_push_n = HARD_MAX_PUSH_N if task.variant == "hard" else MAX_PUSH_N
        self.raise_n = 0.15 if task.variant == "hard" else 0.05  # per 0.1 s while the box does not give
        if task.variant == "hard":  # a heavy, slippery box: leading the face would slide the fingertip off its top
            self.lead_m *= HARD_LEAD_SCALE
        self.quat = tool_quat(PITCH_RAD)
        self.phase = "approach"
        self.t_phase = 0.0
        self.depth_m = -0.015
        self.stuck_s = 0.0
        self.progress_tilt, self.stalled_s = 0.0, 0.0  # the tilt it last saw grow, and how long ago
        self.start = env.last_obs.tcp_pos_m.copy()
        self._init_drifts(env)

    def _init_drifts(self, env: EnvState) -> None:
        """Injected errors (off unless env.teacher_perturb.prob > 0); every draw is made either way.

        - contact_off: the approach ends 3-6 mm off the push point (up/down the face or sideways);
          the teacher sees it 0.3-0.7 s into the push and moves back over 0.3-0.5 s.
        - low_follow: once the box tilts 3-12 deg, the fingertip follows the pivoting face 6-12 mm
          too low (world -z; the learned policies' error, which presses the box down into its
          hinge); the teacher feels the force pass its target + 1.5-2.5 N, or sees it 0.4-0.8 s
          after the drift is complete, and lifts back over 0.3-0.5 s.
        - on_top: the approach runs 25-35 mm too far forward (reached 60 % into it), so the fingertip comes down on the
          top of the flat box (one of the learned policies' two failures: pressing the box into
          the table); the teacher feels the force pass 2-3.5 N and arcs back (up 12-18 mm, back to
          the nominal approach) over 0.6-0.9 s.
        - overpush: 0-0.3 s after the push force first reaches 60 % of its target (the box tilted
          < 5 deg), the teacher's attention lapses: its force
          loop stops and the push goes 4-8 mm deeper over 0.3-0.5 s; it feels the force pass its
          target + 2-3 N (or sees it 0.3 s later) and eases off over 0.3-0.5 s.
        - push_wobble: while pushing, the aim wanders along the push direction (an
          Ornstein-Uhlenbeck offset, std 1-2.5 mm, correlation time 0.3-0.6 s) that the teacher
          does not see; its force loop takes it back, so force changes and force-driven
          corrections appear together in the recording.
        """
        cfg, rng = env.teacher_perturb, env.perturb_rng
        on = rng.random(2) < cfg.prob
        off, low = self._contact_drifts(cfg, rng)
        on = np.concatenate([on, rng.random(2) < cfg.prob])  # drawn after the first two kinds' draws
        top, push = self._push_drifts(cfg, rng)
        self.push_armed_s = None
        on = np.concatenate([on, rng.random(1) < cfg.prob])  # drawn after the other kinds' draws
        wobble = Wobble(
            "push_wobble",
            np.array([1.0, 0.0, 0.0]),
            cfg.scale * rng.uniform(0.001, 0.0025),
            rng.uniform(0.3, 0.6),
            seed=int(rng.integers(2**31)),
        )
        self.drifts: dict[str, Drift] = {}
        for d, flag in zip((off, low, top, push, wobble), on, strict=True):
            if flag and cfg.wants(d.kind):
                self.drifts[d.kind] = d
                env.injected.append(d.log())  # replaced by the final log when the episode ends
        self._drift_logs = env.injected

    def _contact_drifts(self, cfg: PerturbConfig, rng: np.random.Generator) -> tuple[Drift, Drift]:
        """contact_off and low_follow (and the tilt at which the latter starts), drawn in this order."""
        yz = rng.normal(size=2)
        off = Drift(
            "contact_off",
            np.array([0.0, yz[0], yz[1]]),
            cfg.scale * rng.uniform(0.003, 0.006),
            grow_s=self.approach_s,
            see_s=rng.uniform(0.3, 0.7),
            back_s=rng.uniform(0.3, 0.5),
        )
        low = Drift(
            "low_follow",
            np.array([0.0, 0.0, -1.0]),
            cfg.scale * rng.uniform(0.006, 0.012),
            grow_s=rng.uniform(0.3, 0.6),
            see_s=rng.uniform(0.4, 0.8),
            back_s=rng.uniform(0.3, 0.5),
            feel_n=self.force_n + rng.uniform(1.5, 2.5),
        )
        self.low_tilt = np.deg2rad(rng.uniform(3.0, 12.0))
        return off, low

    def _push_drifts(self, cfg: PerturbConfig, rng: np.random.Generator) -> tuple[Drift, Drift]:
        """on_top and overpush (with the lift back and the overpush's delay), drawn in this order."""
        top = Drift(
            "on_top",
            np.array([1.0, 0.0, 0.0]),
            cfg.scale * rng.uniform(0.025, 0.035),
            grow_s=0.6 * self.approach_s,
            see_s=np.inf,
            back_s=rng.uniform(0.6, 0.9),
            feel_n=rng.uniform(2.0, 3.5),
        )
        self.top_lift_m = rng.uniform(0.012, 0.018)
        push = Drift(
            "overpush",
            np.array([1.0, 0.0, 0.0]),
            cfg.scale * rng.uniform(0.004, 0.008),
            grow_s=rng.uniform(0.3, 0.5),
            see_s=0.3,
            back_s=rng.uniform(0.3, 0.5),
            feel_n=self.force_n + rng.uniform(2.0, 3.0),
        )
        self.push_after_s = rng.uniform(0.0, 0.3)  # this long after the force first reaches 60 % of its target
        return top, push

    def _drift_offset(self, obs: Observation, tilt: float) -> np.ndarray:
        """The sum of the injected offsets for this period (zero without drifts)."""
        if not self.drifts:
            return np.zeros(3)
        t_s, f_n = obs.t_ns / 1e9, float(np.linalg.norm(obs.wrench_tcp[-10:, :3].mean(axis=0)))
        out = np.zeros(3)
        off, low = self.drifts.get("contact_off"), self.drifts.get("low_follow")
        if off is not None:
            off.trigger(t_s)  # grows over the approach, so it is seen only once the push has begun
            out += off.update(t_s, 0.1, f_n)
        if low is not None:
            if self.phase == "push" and tilt > self.low_tilt:
                low.trigger(t_s)
            low.update(t_s, 0.1, f_n)
            out += low.offset()
        top = self.drifts.get("on_top")
        if top is not None:
            top.trigger(t_s)
            if top.state == "growing" and self.phase != "approach":
                top.notice(t_s, "seen")  # it missed the box: corrected all the same
            top.update(t_s, 0.1, f_n)
            out += top.offset()
            if top.state == "back":  # arc back over the box's edge rather than drag across its top
                out[2] += self.top_lift_m * np.sin(np.pi * (1.0 - top.frac))
        push = self.drifts.get("overpush")
        if push is not None:
            if self.push_armed_s is not None and t_s >= self.push_armed_s and tilt < np.deg2rad(5.0):
                push.trigger(t_s)
            push.update(t_s, 0.1, f_n)
            out += push.offset()
        wobble = self.drifts.get("push_wobble")
        if wobble is not None and self.phase == "push":
            out += wobble.update(t_s, 0.1, f_n)
        for i, d in enumerate(self.drifts.values()):
            self._drift_logs[i] = d.log()
        return out

    def _stalled(self, tilt: float, f: float, dt: float) -> bool:
        """True once the box, tilted 3 deg or more, has not tipped further (1 deg) for 1 s under the push."""
        if tilt > self.progress_tilt + np.deg2rad(1.0) or tilt > self.release_tilt:
            self.progress_tilt, self.stalled_s = tilt, 0.0
            return False
        self.stalled_s += dt
        return tilt >= np.deg2rad(3.0) and f > 0.8 * self.force_n and self.stalled_s > 1.0

    def _push_point(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pos, rot = self.task.box_pose(self.env)
        local = np.array([-2 * BOX_HALF_M[0], self.lateral_m, 2 * BOX_HALF_M[2] - self.push_height_m])
        # Push horizontally (towards the fixture) whatever the tilt: pushing along the tilted box
        # would press it down and fight the pivot.
        push = np.array([1.0, 0.0, 0.0])
        return pos + rot @ local - rot[:, 0] * TIP_RADIUS_M, push, rot[:, 2]

    def act(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        dt = 0.1
        self.t_phase += dt
        point, n_in, up = self._push_point()
        tilt = self.task.tilt_rad(self.env)
        if self.phase == "approach":
            goal = point + n_in * self.depth_m
            cmd = self.start + min_jerk(self.t_phase / self.approach_s) * (goal - self.start)
            if self.t_phase >= self.approach_s:
                self.phase, self.t_phase = "push", 0.0
            return cmd + self._drift_offset(obs, tilt), self.quat
        if self.phase == "push":
            f = -force_along(obs, n_in)  # the box pushes back against the inward normal
            if f > 0.6 * self.force_n and self.push_armed_s is None:
                self.push_armed_s = obs.t_ns / 1e9 + self.push_after_s
            lapse = "overpush" in self.drifts and self.drifts["overpush"].state == "growing"
            if f > 0.8 * self.force_n and tilt < np.deg2rad(3.0):
                self.stuck_s += dt
                if self.stuck_s > 1.0:  # it does not give: push a little harder, as a person would
                    self.force_n = min(self.force_n + self.raise_n, self.max_push_n)
            elif self._stalled(tilt, f, dt):  # it tipped a little and stopped: the same, mid-pivot
                self.force_n = min(self.force_n + self.raise_n, self.max_push_n)
            target = 0.0 if tilt > self.release_tilt else self.force_n
            rate = np.clip(self.gain_m_s_per_n * (target - f), -self.speed_m_s, self.speed_m_s)
            if not lapse:
                self.depth_m = float(np.clip(self.depth_m + rate * dt, -0.02, 0.03))
            fell_back = self.progress_tilt > np.deg2rad(10.0) and tilt < np.deg2rad(3.0)  # slipped off a heavy box
            if fell_back or (tilt > self.release_tilt and (f < 0.3 or self.depth_m <= -0.005)):
                self.phase, self.t_phase, self.progress_tilt = "retreat", 0.0, 0.0
                self.start = obs.tcp_pos_m.copy()
            # Lead the pivoting face a little: the fingertip's friction then lifts instead of holding back.
            lead = self.lead_m if tilt > np.deg2rad(2.0) and target > 0 else 0.0
            return point + n_in * self.depth_m + up * lead + self._drift_offset(obs, tilt), self.quat
        # retreat: back off and up, wait for the box to settle; try again if it fell back flat
        if tilt < np.deg2rad(20.0) and self.t_phase > 1.0:
            self.phase, self.t_phase, self.depth_m = "approach", 0.0, -0.015
            self.start = obs.tcp_pos_m.copy()
        goal = self.start + np.array([-0.04, 0.0, 0.03])
        return self.start + min_jerk(self.t_phase / 1.0) * (goal - self.start), self.quat
