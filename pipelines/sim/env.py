"""The closed-loop environment that scripted teachers and trained policies both drive.

    env = make_env("box_flip", seed=0, image_size=(128, 128))
    obs = env.reset(seed)                       # -> Observation
    res = env.step(target_tcp_pos_m, target_tcp_quat_xyzw)   # -> StepResult, one 0.1 s period

    env = make_env("box_flip", variant="hard", disturb=DisturbanceConfig())  # hidden physics, one push
    env.disturbance.log()                       # after reset: when, where, how hard

`step` moves the TCP (a mocap body: a stiff position controller) from the previous target to
the new one, linear in position and slerp in orientation, over the 50 physics steps (500 Hz) of
one control period. A target further than `MAX_SPEED_M_S` / `MAX_ANG_SPEED_RAD_S` allows in one
period is shortened along the same direction, and positions are clipped to the task workspace.

Types (all numpy, float64 unless said):
- `Observation.t_ns: int` sim time of the observation (ns since reset; the recorder adds an epoch)
- `Observation.rgb: (H, W, 3) uint8` wrist camera, rendered at `t_ns`
- `Observation.tcp_pos_m: (3,)`, `Observation.tcp_quat_xyzw: (4,)` TCP pose, world = base frame
- `Observation.wrench_t_ns: (n,) int64`, `Observation.wrench_tcp: (n, 6)` F/T samples of the
  period just ended (n = 50 at 500 Hz; n = 1 after reset): Fx, Fy, Fz [N], Tx, Ty, Tz [N m] in
  the TCP frame, torque about the TCP point, the wrench the environment applies to the
  fingertip (a table under a tool pushing down gives +z in the world), plus sensor noise and a
  per-episode bias.
- `StepResult.success / failure / done: bool`, `StepResult.reason: str` (why it ended, or "")
- `StepResult.pose_t_ns (n,) int64, pose_pos_m (n, 3), pose_quat_xyzw (n, 4)`: the TCP pose at
  every physics step of the period; `frames: list[(t_ns, rgb)]` camera frames rendered at
  `camera_rate_hz` during the period (the last one is `obs.rgb`); `cmd_pos_m`, `cmd_quat_xyzw`:
  the target actually used; `max_force_n`: the largest noise-free contact force of the period.

Camera frames are rendered on the grid `t_ns * rate // 1e9` changes, so the 10 Hz policy
observations are exactly the 30 Hz recording frames at the control instants.

A push (`disturb.py`) is applied through `xfrc_applied` at the physics steps of its window; one
on the tool also reaches the wrist sensor. `render=False` returns empty (0, 0, 3) frames.

`done` is success, failure (force limit at any physics step, a task rule, or the task's
`max_duration_s`); `step` after that raises RuntimeError, a NaN/inf target or a zero quaternion
raises ValueError. `env.params` holds the episode's randomized parameters, `env.task` the rules
(`success_rule`, `failure_rule`, `force_limit_n`, `max_duration_s`).
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from pipelines.sim.disturb import TOOL_BODY, Disturbance, DisturbanceConfig, draw
from pipelines.sim.scene import PHYSICS_DT_S
from pipelines.sim.tasks import Task, get_task
from pipelines.sim.tasks.perturb import PerturbConfig
from pipelines.sim.types import Observation, StepResult

__all__ = [
    "CONTROL_PERIOD_S",
    "MAX_SPEED_M_S",
    "MAX_ANG_SPEED_RAD_S",
    "Observation",
    "StepResult",
    "SimEnv",
    "make_env",
    "contact_wrench_world",
]

CONTROL_PERIOD_S = 0.1
MAX_SPEED_M_S = 0.25  # faster targets are shortened: what a cautious robot controller does
MAX_ANG_SPEED_RAD_S = 1.5
FORCE_NOISE_STD_N = 0.04  # white noise of a good 6-axis F/T sensor
TORQUE_NOISE_STD_NM = 0.002
FORCE_BIAS_MAX_N = 0.15  # per-episode offset left after a real sensor's tare
TORQUE_BIAS_MAX_NM = 0.004

_NS = 1_000_000_000
_DT_NS = int(round(PHYSICS_DT_S * _NS))
_STEPS_PER_PERIOD = int(round(CONTROL_PERIOD_S / PHYSICS_DT_S))


def contact_wrench_world(model: mujoco.MjModel, data: mujoco.MjData, geom_id: int, point: np.ndarray) -> np.ndarray:
    """(6,) sum of contact forces on `geom_id` (world axes) and their torque about `point`."""
    out = np.zeros(6)
    if data.ncon == 0:
        return out
    geoms = data.contact.geom
    idx = np.flatnonzero((geoms[:, 0] == geom_id) | (geoms[:, 1] == geom_id))
    f6 = np.zeros(6)
    for i in idx:
        mujoco.mj_contactForce(model, data, int(i), f6)
        frame = data.contact.frame[i].reshape(3, 3)
        # mj_contactForce is the force geom1 exerts on geom2, in the contact frame.
        f_world = frame.T @ f6[:3]
        if geoms[i, 0] == geom_id:
            f_world = -f_world
        out[:3] += f_world
        r = data.contact.pos[i] - point
        out[3] += r[1] * f_world[2] - r[2] * f_world[1]  # r x f, written out: np.cross is slow on (3,)
        out[4] += r[2] * f_world[0] - r[0] * f_world[2]
        out[5] += r[0] * f_world[1] - r[1] * f_world[0]
    return out


def _render_due(t_prev_ns: int, t_ns: int, rate_hz: float) -> bool:
    return int(t_ns * rate_hz) // _NS > int(t_prev_ns * rate_hz) // _NS


class SimEnv:
    """One task, one MuJoCo model and one Renderer, reused over episodes (`reset` re-randomizes)."""

    def __init__(
        self,
        task: Task,
        seed: int = 0,
        image_size: tuple[int, int] = (128, 128),
        camera_rate_hz: float = 10.0,
        render: bool = True,
        disturb: DisturbanceConfig | None = None,
    ) -> None:
        if camera_rate_hz <= 0 or (camera_rate_hz * CONTROL_PERIOD_S) % 1 > 1e-9:
            raise ValueError(f"camera_rate_hz: expected a positive multiple of 10, got {camera_rate_hz}")
        self.task = task
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.camera_rate_hz = float(camera_rate_hz)
        self.model = mujoco.MjModel.from_xml_string(task.build_xml(self.image_size))
        self.data = mujoco.MjData(self.model)
        # Without a renderer (teacher-only checks) every frame is an empty (0, 0, 3) array.
        self.renderer = (
            mujoco.Renderer(self.model, height=self.image_size[1], width=self.image_size[0]) if render else None
        )
        self.tip_geom = self.model.geom("tip").id
        self.tcp_body = self.model.body("tcp").id
        self.tcp_mocap = self.model.body("tcp").mocapid[0]
        self.seed = seed
        self.params: dict[str, float] = {}
        # Teacher hooks: drifts injected into the scripted teacher (off by default; see tasks/perturb.py)
        # and what the episode's teacher injected, for the recording's summary.
        self.teacher_perturb = PerturbConfig()
        self.injected: list[dict] = []
        # External pushes (off by default; see disturb.py): the config, and this episode's push.
        self.disturb = disturb
        self.disturbance: Disturbance | None = None
        self.t_ns = 0
        self.done = True
        self.reset(seed)

    # ------------------------------------------------------------------ sensing
    def true_wrench_world(self) -> np.ndarray:
        """Noise-free (6,) contact wrench on the fingertip, world axes, torque about the TCP point."""
        return contact_wrench_world(self.model, self.data, self.tip_geom, self.data.mocap_pos[self.tcp_mocap])

    def _sensor_tcp(self, wrench_world: np.ndarray, noise: np.ndarray) -> np.ndarray:
        rot_wt = self.data.xmat[self.tcp_body].reshape(3, 3)  # world from TCP
        w = np.concatenate([rot_wt.T @ wrench_world[:3], rot_wt.T @ wrench_world[3:]])
        return w + self._bias + noise

    def _render(self) -> np.ndarray:
        if self.renderer is None:
            return np.zeros((0, 0, 3), np.uint8)
        self.renderer.update_scene(self.data, camera="wrist")
        return self.renderer.render().copy()

    def _noise(self, n: int) -> np.ndarray:
        std = np.array([FORCE_NOISE_STD_N] * 3 + [TORQUE_NOISE_STD_NM] * 3)
        return self._sensor_rng.normal(size=(n, 6)) * std

    # ------------------------------------------------------------------ API
    def reset(self, seed: int | None = None) -> Observation:
        """Start a new episode; `seed` fixes the randomized parameters, the sensor noise and the teacher."""
        if seed is not None:
            self.seed = int(seed)
        ss = np.random.SeedSequence([self.seed, 7919])
        # A fourth stream for injected drifts: the first three stay what they were without it.
        param_rng, sensor_rng, self.teacher_rng, self.perturb_rng = (np.random.default_rng(s) for s in ss.spawn(4))
        # Two more streams, spawned after those four (which they leave as they were): a hard
        # variant's hidden parameters, and the external push.
        hidden_rng, disturb_rng = (np.random.default_rng(s) for s in ss.spawn(2))
        self.injected = []
        self._sensor_rng = sensor_rng
        mujoco.mj_resetData(self.model, self.data)
        drawn = self.task.randomize(self.model, self.data, param_rng, hidden_rng)
        self.params = {k: float(v) for k, v in drawn.items()}
        self.disturbance = None if self.disturb is None else draw(self.disturb, disturb_rng, self.task.disturb_body)
        pos, quat = self.task.initial_tcp(self.params)
        self.data.mocap_pos[self.tcp_mocap] = pos
        self.data.mocap_quat[self.tcp_mocap] = np.roll(quat, 1)
        mujoco.mj_forward(self.model, self.data)
        self._bias = np.concatenate(
            [
                sensor_rng.uniform(-FORCE_BIAS_MAX_N, FORCE_BIAS_MAX_N, 3),
                sensor_rng.uniform(-TORQUE_BIAS_MAX_NM, TORQUE_BIAS_MAX_NM, 3),
            ]
        )
        self.task.on_reset(self)
        self.t_ns = 0
        self.done = False
        self.cmd_pos, self.cmd_quat = pos.copy(), np.asarray(quat, float).copy()
        wrench = self._sensor_tcp(self.true_wrench_world(), self._noise(1)[0])
        self.last_obs = Observation(
            0, self._render(), pos.copy(), np.asarray(quat, float).copy(), np.zeros(1, np.int64), wrench[None, :]
        )
        return self.last_obs

    def _limit_target(
        self, pos: np.ndarray, quat: np.ndarray, origin: tuple | None = None, period_s: float = CONTROL_PERIOD_S
    ) -> tuple[np.ndarray, Rotation]:
        """The target clipped and shortened for a move of `period_s` from `origin` (pos, quat; default:
        the last command)."""
        pos, q = np.asarray(pos, float).reshape(3), np.asarray(quat, float).reshape(4)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(q)) and np.linalg.norm(q) > 1e-6):
            raise ValueError(f"target: expected a finite position and a non-zero quaternion, got {pos}, {q}")
        from_pos, from_quat = origin if origin is not None else (self.cmd_pos, self.cmd_quat)
        lo, hi = self.task.workspace_m
        pos = np.clip(pos, lo, hi)
        delta = pos - from_pos
        max_step = MAX_SPEED_M_S * period_s
        dist = float(np.linalg.norm(delta))
        if dist > max_step:
            pos = from_pos + delta * (max_step / dist)
        r_prev = Rotation.from_quat(from_quat)
        rel = (r_prev.inv() * Rotation.from_quat(q / np.linalg.norm(q))).as_rotvec()
        ang = float(np.linalg.norm(rel))
        max_ang = MAX_ANG_SPEED_RAD_S * period_s
        if ang > max_ang:
            rel *= max_ang / ang
        return pos, Rotation.from_rotvec(rel)

    def _switch_path(
        self, pos_path: np.ndarray, quat_path: np.ndarray, after_s: float, *target: np.ndarray
    ) -> np.ndarray:
        """A command that arrives `after_s` into the period (a policy's compute time, irdp-eval
        --latency-ms): the physics steps from then on head from the pose reached to `target` (pos,
        quat), limited for the time left. Rewrites the paths' rows in place; returns the new position."""
        n = len(pos_path)
        k = min(max(int(round(after_s / PHYSICS_DT_S)), 0), n - 1)
        origin = (pos_path[k - 1], quat_path[k - 1]) if k > 0 else (self.cmd_pos, self.cmd_quat)
        target_pos, rel = self._limit_target(target[0], target[1], origin, (n - k) * PHYSICS_DT_S)
        alphas = np.arange(1, n - k + 1) / (n - k)
        pos_path[k:] = origin[0] + alphas[:, None] * (target_pos - origin[0])
        quat_path[k:] = (
            Rotation.from_quat(origin[1]) * Rotation.from_rotvec(alphas[:, None] * rel.as_rotvec())
        ).as_quat()
        return target_pos

    def step(
        self, target_tcp_pos_m: np.ndarray, target_tcp_quat_xyzw: np.ndarray, switch: tuple | None = None
    ) -> StepResult:
        """Advance one control period (0.1 s) tracking the target (see the module docstring);
        `switch` = (after_s, pos, quat): a new target from after_s into the period on."""
        if self.done:
            raise RuntimeError("step() after the episode ended: call reset()")
        n = _STEPS_PER_PERIOD
        target_pos, rel = self._limit_target(target_tcp_pos_m, target_tcp_quat_xyzw)
        alphas = np.arange(1, n + 1) / n
        pos_path = self.cmd_pos + alphas[:, None] * (target_pos - self.cmd_pos)
        rot_path = Rotation.from_quat(self.cmd_quat) * Rotation.from_rotvec(alphas[:, None] * rel.as_rotvec())
        quat_path = rot_path.as_quat()  # x, y, z, w
        if switch is not None:  # the command changes inside the period (irdp-eval --latency-ms)
            target_pos = self._switch_path(pos_path, quat_path, *switch)
        t_wrench, wrench, frames, max_force, failure_reason = self._physics(pos_path, quat_path)
        self.cmd_pos, self.cmd_quat = target_pos, quat_path[-1].copy()
        success, reason = (False, failure_reason) if failure_reason else self.task.evaluate(self)
        failure = bool(failure_reason)
        if not success and not failure and self.t_ns >= int(self.task.max_duration_s * _NS):
            failure, reason = True, f"time limit {self.task.max_duration_s:g} s reached"
        self.done = success or failure
        obs = Observation(self.t_ns, frames[-1][1], pos_path[-1].copy(), quat_path[-1].copy(), t_wrench, wrench)
        self.last_obs = obs
        return StepResult(
            obs,
            success,
            failure,
            self.done,
            reason,
            t_wrench.copy(),
            pos_path,
            quat_path,
            frames,
            target_pos.copy(),
            quat_path[-1].copy(),
            max_force,
        )

    def _physics(self, pos_path: np.ndarray, quat_path: np.ndarray) -> tuple:
        """The period's physics steps along the mocap path: (wrench stamps, sensor wrench rows,
        frames rendered, the largest contact force, the task's failure reason or "")."""
        d, n = self.data, _STEPS_PER_PERIOD
        quat_path_wxyz = np.roll(quat_path, 1, axis=1)
        noise = self._noise(n)
        t_wrench = np.zeros(n, np.int64)
        wrench = np.zeros((n, 6))
        frames: list[tuple[int, np.ndarray]] = []
        max_force = 0.0
        failure_reason = ""
        for k in range(n):
            d.mocap_pos[self.tcp_mocap] = pos_path[k]
            d.mocap_quat[self.tcp_mocap] = quat_path_wxyz[k]
            self.task.before_physics(self)
            pushed = self._push(self.disturbance) if self.disturbance is not None else None
            mujoco.mj_step(self.model, d)
            t_prev, self.t_ns = self.t_ns, self.t_ns + _DT_NS
            w_world = self.true_wrench_world()
            force = float(np.linalg.norm(w_world[:3]))
            max_force = max(max_force, force)
            if not failure_reason:
                failure_reason = self.task.physics_failure(self, force)
            t_wrench[k] = self.t_ns
            # The wrist sensor carries the tool: it feels a push on the tool as well as the contacts.
            wrench[k] = self._sensor_tcp(w_world if pushed is None else w_world + pushed, noise[k])
            if _render_due(t_prev, self.t_ns, self.camera_rate_hz):
                frames.append((self.t_ns, self._render()))
        return t_wrench, wrench, frames, max_force, failure_reason

    def _push(self, push: Disturbance) -> np.ndarray | None:
        """Set the external force of the physics step starting now (zero outside the push window).

        Returns the push as a (6,) world wrench about the TCP point when it acts on the tool (what the
        wrist sensor adds to the contacts), else None.
        """
        body = self.model.body(push.body).id
        force = push.force_at(self.t_ns / _NS)
        self.data.xfrc_applied[body, :3] = 0.0 if force is None else force
        if force is None or body != self.model.body(TOOL_BODY).id:
            return None
        r = self.data.xipos[body] - self.data.mocap_pos[self.tcp_mocap]
        return np.concatenate([force, np.cross(r, force)])

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()


def make_env(
    task: str,
    seed: int = 0,
    image_size: tuple[int, int] = (128, 128),
    camera_rate_hz: float = 10.0,
    variant: str = "nominal",
    disturb: DisturbanceConfig | None = None,
    render: bool = True,
) -> SimEnv:
    """A ready environment (already reset with `seed`). `camera_rate_hz=30` renders the recording frames.

    `variant` "hard" draws the task's hidden physical parameters per seed (`irdp-sim tasks`);
    `disturb` adds one external push per episode (`env.disturbance.log()` after the episode);
    `render=False` skips the camera (teacher-only checks).
    """
    return SimEnv(
        get_task(task, variant),
        seed=seed,
        image_size=image_size,
        camera_rate_hz=camera_rate_hz,
        render=render,
        disturb=disturb,
    )
