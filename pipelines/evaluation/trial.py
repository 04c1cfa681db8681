"""One closed-loop trial: an episode of the sim driven by a runner (in-process or served) until the
task's success or failure rule fires, with the policy's compute time spent in simulated time."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from irdp_data.errors import ConfigError
from pipelines.evaluation.latency import CONTROL_PERIOD_MS, NO_LATENCY, CommandTimeline, Latency, refresh_delay
from pipelines.evaluation.observation import ObservationAdapter

__all__ = ["Trial", "run_trial", "apply_latency"]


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
    # per step, the command at the period's start: (chunk start step, chunk row), (-1, -1) for the initial pose ...
    command_chunk: list[tuple[int, int]] = field(default_factory=list)
    command_pos_m: np.ndarray | None = None  # (n, 3) ... and its position
    # ... and a target that became ready inside the period: (ms into it, chunk start, row), None where none did
    switches: list[tuple[float, int, int] | None] = field(default_factory=list)
    switch_pos_m: np.ndarray | None = None  # (n, 3) the switched-to positions, NaN where none
    disturbance: dict[str, Any] | None = None  # the push the env applied in this trial, as it logs it
    sensor: dict[str, Any] | None = None  # through a simulated wrist sensor: the wrench offset the policy saw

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
            "first_command_step": first,  # the first period that starts with a policy target (not the initial pose)
            "stale_steps": sum(s != k for k, s in enumerate(self.command_source)),  # commands older than their step
            "switches": sum(w is not None for w in self.switches),  # commands replaced inside a period
        }
        if self.disturbance is not None:
            out["disturbance"] = self.disturbance
        if self.sensor is not None:
            out["sensor"] = self.sensor
        return out


class _Log:
    """The per-step arrays of a trial, appended as it runs."""

    def __init__(self) -> None:
        self.t_s, self.f_world, self.f_t, self.f_n, self.true_f = [], [], [], [], []
        self.pos, self.quat, self.w_tcp, self.frames, self.lat, self.refreshed, self.source = ([] for _ in range(7))
        self.chunk, self.cmd_pos, self.switches, self.switch_pos = [], [], [], []

    def command(self, start: tuple, source: int, switch: tuple | None) -> None:
        """The period's commands: `start` and the `switch` target as (pos, quat, chunk start, row)."""
        self.source.append(source)
        self.chunk.append(start[2:])
        self.cmd_pos.append(start[0])
        self.switches.append(None if switch is None else (1000.0 * switch[0], *switch[1][2:]))
        self.switch_pos.append(np.full(3, np.nan) if switch is None else switch[1][0])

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
            command_chunk=self.chunk,
            command_pos_m=np.asarray(self.cmd_pos),
            switches=self.switches,
            switch_pos_m=np.asarray(self.switch_pos),
            disturbance=_disturbance_log(env),
            sensor=env.offset_log(np.asarray(self.w_tcp)) if hasattr(env, "offset_log") else None,
        )


def _disturbance_log(env: Any) -> dict[str, Any] | None:
    """The env's record of the push it applied this episode (an env with disturbances has one)."""
    d = getattr(env, "disturbance", None)
    if d is None:
        return None
    from dataclasses import asdict, is_dataclass

    raw = asdict(d) if is_dataclass(d) else dict(d)
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in raw.items()}


def apply_latency(runner: Any, latency: Latency) -> None:
    """Set the runner's refresh delay for `latency`'s slow loop; a slow loop the chunk cannot cover is refused."""
    d, early = refresh_delay(latency)
    if not hasattr(runner, "set_refresh_delay"):
        if d:
            raise ConfigError(
                "--latency-ms: a slow-loop latency needs the in-process runner (its chunk continues while the "
                "next computes); with --server give FAST only, as --latency-ms 0,FAST"
            )
        return
    most = runner.max_refresh_delay()
    if d > most:
        raise ConfigError(
            f"--latency-ms: slow-loop latency {latency.slow_ms:g} ms does not fit the chunk: at most "
            f"{most * CONTROL_PERIOD_MS:g} ms here (h_o + h_e + ceil(SLOW / {CONTROL_PERIOD_MS:g} ms) + l - 1 "
            "<= horizon, and at most h_e periods)"
        )
    runner.set_refresh_delay(d, early)


def _push_targets(timeline: CommandTimeline, runner: Any, target: Any, step: int, latency: Latency) -> None:
    """This step's targets onto the timeline: the runner's (ready FAST ms after the observation) and
    the early target of a chunk still computing (ready SLOW + FAST ms after that chunk's observation)."""
    period = CONTROL_PERIOD_MS
    if target is not None:
        entry = (target.pos_m, target.quat_xyzw, step - target.fast_step, target.chunk_row)
        timeline.push((step, 0), step * period + latency.fast_ms, entry)
    early = getattr(runner, "early", None)
    if early is not None:
        start = step - early.fast_step
        entry = (early.pos_m, early.quat_xyzw, start, early.chunk_row)
        timeline.push((step, 1), start * period + latency.slow_ms + latency.fast_ms, entry)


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
    task's success or failure rule fires (or `max_steps`). With `latency` (pipelines/evaluation/latency.py)
    a refresh keeps the current chunk in service for its SLOW ms, each target is ready FAST ms after
    its observation, and one ready inside a period is switched to there; until the first is ready the
    initial pose is held while the sim moves on."""
    obs = env.reset(seed)
    apply_latency(runner, latency)
    runner.reset(seed)
    adapter.reset()
    use_images = runner.use_images if hasattr(runner, "use_images") else runner.policy.config.window.use_images
    log, timeline = _Log(), CommandTimeline((obs.tcp_pos_m.copy(), obs.tcp_quat_xyzw.copy(), -1, -1))
    while True:
        step = len(log.lat)
        row = adapter.row(obs, use_images)
        log.observe(obs, adapter, keep_frames)
        t0 = time.perf_counter()
        target = runner.act(row)
        log.lat.append(1000 * (time.perf_counter() - t0))
        log.refreshed.append(bool(target is not None and target.refreshed))
        if latency.zero:
            start, source, switch = (
                (target.pos_m, target.quat_xyzw, step - target.fast_step, target.chunk_row),
                step,
                None,
            )
        else:
            _push_targets(timeline, runner, target, step, latency)
            start, source, switch = timeline.period(step)
        log.command(start, source, switch)
        res = env.step(start[0], start[1]) if switch is None else env.step(*start[:2], (switch[0], *switch[1][:2]))
        log.true_f.append(res.max_force_n)
        obs = res.obs
        if res.done or (max_steps is not None and len(log.lat) >= max_steps):
            break
    return log.trial(seed, res, obs, runner, env)
