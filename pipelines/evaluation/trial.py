"""One closed-loop trial: an episode of the sim driven by a runner (in-process or served) until the
task's success or failure rule fires, with the policy's compute time spent in simulated time."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipelines.evaluation.latency import NO_LATENCY, CommandQueue, Latency, ready_step
from pipelines.evaluation.observation import ObservationAdapter

__all__ = ["Trial", "run_trial"]


@dataclass
class Trial:
    seed: int
    success: bool
    failure: bool
    reason: str
    steps: int
    duration_s: float
    max_force_n: float  # largest noise-free contact force of the trial
    latency_ms: list[float] = field(default_factory=list)  # policy time per control step (wall clock)
    # per step, for plots and recordings (not written to JSON)
    t_s: np.ndarray | None = None
    force_world: np.ndarray | None = None  # (n, 3) 10 Hz measured force, world axes
    force_500hz_t_s: np.ndarray | None = None
    force_500hz_n: np.ndarray | None = None  # |F| of every sensor sample
    true_force_n: np.ndarray | None = None  # per period: max noise-free |F|
    frames: list[np.ndarray] = field(default_factory=list)  # rendered RGB at each control step
    tcp_pos_m: np.ndarray | None = None  # (n, 3) observed TCP poses and (n, 6) TCP-frame wrench rows
    tcp_quat_xyzw: np.ndarray | None = None
    wrench_tcp: np.ndarray | None = None
    attention: list[Any] = field(default_factory=list)
    refreshed: list[bool] = field(default_factory=list)
    # the observation step each step's command was computed from (-1: the initial pose, before any target was ready)
    command_source: list[int] = field(default_factory=list)
    disturbance: dict[str, Any] | None = None  # the push the env applied in this trial, as it logs it

    def summary(self) -> dict[str, Any]:
        lat = np.asarray(self.latency_ms) if self.latency_ms else np.zeros(1)
        first = next((k for k, s in enumerate(self.command_source) if s >= 0), len(self.command_source))
        out = {
            "seed": self.seed,
            "success": self.success,
            "failure": self.failure,
            "reason": self.reason,
            "steps": self.steps,
            "duration_s": round(self.duration_s, 3),
            "max_force_n": round(self.max_force_n, 3),
            "latency_ms_mean": round(float(lat.mean()), 3),
            "latency_ms_p99": round(float(np.percentile(lat, 99)), 3),
            "first_command_step": first,  # the control step the policy's first target was commanded at
            "stale_steps": sum(s != k for k, s in enumerate(self.command_source)),  # commands older than their step
        }
        if self.disturbance is not None:
            out["disturbance"] = self.disturbance
        return out


class _Log:
    """The per-step arrays of a trial, appended as it runs."""

    def __init__(self) -> None:
        self.t_s, self.f_world, self.f_t, self.f_n, self.true_f = [], [], [], [], []
        self.pos, self.quat, self.w_tcp, self.frames, self.lat, self.refreshed, self.source = ([] for _ in range(7))

    def observe(self, obs: Any, adapter: ObservationAdapter, keep_frames: bool) -> None:
        from scipy.spatial.transform import Rotation

        rot = Rotation.from_quat(obs.tcp_quat_xyzw)
        self.t_s.append(obs.t_ns / 1e9)
        self.w_tcp.append(adapter.last_wrench_tcp)
        self.f_world.append(rot.apply(adapter.last_wrench_tcp[:3]))
        self.f_t.append(obs.wrench_t_ns / 1e9)
        self.f_n.append(np.linalg.norm(rot.apply(obs.wrench_tcp[:, :3]), axis=1))
        self.pos.append(obs.tcp_pos_m)
        self.quat.append(obs.tcp_quat_xyzw)
        if keep_frames:
            self.frames.append(obs.rgb)

    def trial(self, seed: int, res: Any, obs: Any, runner: Any, env: Any) -> Trial:
        return Trial(
            seed,
            bool(res.success),
            bool(res.failure),
            res.reason,
            len(self.lat),
            obs.t_ns / 1e9,
            float(max(self.true_f)),
            latency_ms=self.lat,
            t_s=np.asarray(self.t_s),
            force_world=np.asarray(self.f_world),
            force_500hz_t_s=np.concatenate(self.f_t),
            force_500hz_n=np.concatenate(self.f_n),
            true_force_n=np.asarray(self.true_f),
            frames=self.frames,
            tcp_pos_m=np.asarray(self.pos),
            tcp_quat_xyzw=np.asarray(self.quat),
            wrench_tcp=np.asarray(self.w_tcp),
            attention=list(runner.attention),
            refreshed=self.refreshed,
            command_source=self.source,
            disturbance=_disturbance_log(env),
        )


def _disturbance_log(env: Any) -> dict[str, Any] | None:
    """The env's record of the push it applied this episode (an env with disturbances has one)."""
    d = getattr(env, "disturbance", None)
    if d is None:
        return None
    from dataclasses import asdict, is_dataclass

    raw = asdict(d) if is_dataclass(d) else dict(d)
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in raw.items()}


def run_trial(
    env: Any,
    runner: Any,
    adapter: ObservationAdapter,
    seed: int,
    keep_frames: bool = False,
    latency: Latency = NO_LATENCY,
    max_steps: int | None = None,
) -> Trial:
    """One episode of `env` from `seed`, driven by `runner` (in-process, or a ServedRunner) until the
    task's success or failure rule fires (or `max_steps`). With `latency`, the target computed from
    the observation at step k is commanded from `ready_step(k, ...)` on; until one is ready the
    previous command (at first the initial pose) is held while the sim moves on."""
    obs = env.reset(seed)
    runner.reset(seed)
    adapter.reset()
    use_images = runner.use_images if hasattr(runner, "use_images") else runner.policy.config.window.use_images
    log, queue, chunk_start = _Log(), CommandQueue((obs.tcp_pos_m.copy(), obs.tcp_quat_xyzw.copy())), 0
    while True:
        step = len(log.lat)
        row = adapter.row(obs, use_images)
        log.observe(obs, adapter, keep_frames)
        t0 = time.perf_counter()
        target = runner.act(row)
        log.lat.append(1000 * (time.perf_counter() - t0))
        log.refreshed.append(target.refreshed)
        if latency.zero:
            pos, quat, source = target.pos_m, target.quat_xyzw, step
        else:
            chunk_start = step if target.refreshed else chunk_start
            queue.push(step, ready_step(step, chunk_start, latency), (target.pos_m, target.quat_xyzw))
            (pos, quat), source = queue.command(step)
        log.source.append(source)
        res = env.step(pos, quat)
        log.true_f.append(res.max_force_n)
        obs = res.obs
        if res.done or (max_steps is not None and len(log.lat) >= max_steps):
            break
    return log.trial(seed, res, obs, runner, env)
