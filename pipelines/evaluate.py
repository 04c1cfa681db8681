"""irdp-eval: run a trained policy closed loop in a MuJoCo task and score it by the task's rules.

    irdp-eval --checkpoint runs/flip/last --task box_flip --trials 20 --out eval/flip
    irdp-eval --checkpoint runs/flip/last --task box_flip --data flip.zarr --out eval/flip --rerun
    irdp-eval --checkpoint runs/flip_dp/last --task box_flip --mode receding --out eval/flip_dp
    irdp-eval --server tcp://127.0.0.1:5555 --task box_flip --no-plots --out eval/flip_served

With --server the trials run through a running `irdp-serve` (the robot's path: observation rows
sent by `irdp_model.client.PolicyClient`, the runner on the server) instead of an in-process
runner; with the same checkpoint, seeds and inference settings the results are the same, trial
for trial (tested). The server's --exec-horizon, --latency and --mode must match this command's.
The attention figure (plots of an in-process run of a transformer) comes from a second run of
the first seed with the attention recorded, which takes the runner off its incremental path
(equal to it only to float rounding): the scored trials are the same with or without --no-plots,
in-process or served (tested).

Trials use held-out seeds --seed-base + i (default 1000000 + i; `irdp-sim record` uses 0, 1, ...),
so the scene, the sensor noise and the policy's noise differ from every demonstration. SSL
models run with consistent inference (paper Alg. 1), the others (DP, variants without SSL) with
receding-horizon execution; both refresh the slow loop every --exec-horizon steps (paper: 6).

The policy sees what the ingest would have stored: the frame rendered at the recording's camera
size, JPEG-compressed as the recorder does, decoded and resized to the dataset's image size as
the ingest does (`irdp_data.images.decode_compressed`, scaled or not as the dataset's
`jpeg_scaled_decode` says); the wrench at the 10 Hz instants as the ingest samples it (optionally its
causal mean). --data reads these settings (and the recorded seeds, which must not overlap the
evaluation's, and the adaptive-stiffness parameters the --rerun recording's k_adp and virtual
target are computed with) from the training dataset; without it the recorder's and the ingest's
defaults apply, except the JPEG decoding, which follows the ingest configuration the checkpoint
stores (irdp-train keeps its dataset's).

OUT gets results.json (per trial: seed, success, reason, steps, forces, latency), results.md (the
table), wrench/trial_NNN.png (force curves with the task's limit), strip.png (camera frames of
selected rollouts), attention.png (first-layer attention to visual vs force tokens over the first
rollout, transformer models) and, with --rerun, rollout.rrd (the first rollout, dataset layout).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.cli_runner import guarded
from irdp_data.compliance import StiffnessParams
from irdp_data.errors import ConfigError
from irdp_model.inference_config import InferenceConfig

__all__ = [
    "EvalConfig",
    "ObservationAdapter",
    "ServedRunner",
    "Trial",
    "run_trial",
    "dataset_rows",
    "evaluate",
    "results_markdown",
    "plot_wrench",
    "plot_attention",
    "image_strip",
    "smooth",
    "build_parser",
    "main",
]

HELP = "evaluate a checkpoint closed loop in a MuJoCo task"
DEFAULT_SEED_BASE = 1_000_000
RECORDER_JPEG_QUALITY = 90  # pipelines.sim.record.JPEG_QUALITY (kept here so --help stays light)


def _size(text: str) -> tuple[int, int]:
    from pipelines.sim.record_cli import parse_image_size

    return parse_image_size(text)


@dataclass
class EvalConfig:
    """One evaluation: task, trials and how the policy is executed (the flags of irdp-eval are these fields)."""

    task: str = field(default="box_flip", metadata={"required": True})  # box_flip, switch_toggle or hole_insert
    trials: int = 20  # number of trials, seeds seed_base .. seed_base + trials - 1 (the paper runs 20)
    seed_base: int = DEFAULT_SEED_BASE  # first trial seed (must not be a recorded seed; irdp-sim record uses 0, 1, ...)
    method: str = ""  # label in the tables ('': the checkpoint's variant)
    inference: InferenceConfig = field(
        default_factory=InferenceConfig
    )  # mode, h_e, l, fast path (irdp_model/inference_config.py)
    camera_size: tuple[int, int] | None = field(
        default=None, metadata={"parse": _size, "metavar": "WxH"}
    )  # rendered WIDTHxHEIGHT (none: the dataset's recording, else 128x128)
    image_size: tuple[int, int] | None = field(
        default=None, metadata={"parse": _size, "metavar": "WxH"}
    )  # policy image WIDTHxHEIGHT as stored by the ingest (none: the dataset's)
    jpeg_quality: int = RECORDER_JPEG_QUALITY  # 0 skips the JPEG round trip
    wrench_mean_s: float = field(
        default=0.0, metadata={"flag": "--wrench-mean"}
    )  # ingest --wrench-mean window in s (read from --data when given)
    strip_trials: int = 3  # rollouts shown in strip.png (successes and failures first)
    plots: bool = field(
        default=True, metadata={"help": "skip PNGs (wrench curves, strip, attention)"}
    )  # write the per-trial wrench PNGs, the strip and the attention figure
    rerun: bool = False  # also write rollout.rrd of the first trial
    max_seconds: float | None = None  # trial time limit in s if shorter than the task's (smoke runs; none: the task's)

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ConfigError(f"--trials: expected >= 1, got {self.trials}")
        if self.seed_base < 0:
            raise ConfigError(f"--seed-base: expected >= 0, got {self.seed_base}")
        if self.max_seconds is not None and self.max_seconds <= 0:
            raise ConfigError(f"--max-seconds: expected > 0, got {self.max_seconds}")
        if not 0 <= self.jpeg_quality <= 100:
            raise ConfigError(f"--jpeg-quality: expected 0..100, got {self.jpeg_quality}")

    @property
    def seeds(self) -> list[int]:
        return [self.seed_base + i for i in range(self.trials)]


# --------------------------------------------------------------------------------------------
# What the policy sees


class ObservationAdapter:
    """Sim observations -> 10 Hz `ObsRow`s in the dataset's conventions (see the module docstring)."""

    def __init__(
        self,
        wrench_key: str,
        image_size: tuple[int, int] | None,
        jpeg_quality: int,
        wrench_mean_s: float,
        scaled_decode: bool = True,
    ) -> None:
        """`scaled_decode`: the JPEG decoded as the training dataset's ingest decoded it (its
        `jpeg_scaled_decode`; a new dataset's default: scaled)."""
        self.wrench_key, self.image_size = wrench_key, image_size
        self.jpeg_quality, self.window_ns = jpeg_quality, int(round(wrench_mean_s * 1e9))
        self.scaled_decode = scaled_decode
        self._t = np.zeros(0, np.int64)
        self._w = np.zeros((0, 6))
        self.last_wrench_tcp = np.zeros(6)  # TCP-frame wrench of the newest row (for plots)

    def reset(self) -> None:
        self._t, self._w = np.zeros(0, np.int64), np.zeros((0, 6))

    def image(self, rgb: np.ndarray) -> np.ndarray:
        from irdp_data.images import decode_compressed, encode_image, resize_rgb

        if self.jpeg_quality:  # decoded and resized by the ingest's own function
            jpeg = encode_image(rgb, "jpeg", self.jpeg_quality)
            return decode_compressed("jpeg", jpeg, self.image_size, scaled=self.scaled_decode)
        return resize_rgb(rgb, self.image_size) if self.image_size else rgb

    def wrench_tcp(self, obs: Any) -> np.ndarray:
        """The ingest's 10 Hz wrench at obs.t_ns: the sample there, or its causal mean over the window."""
        from irdp_data.sync import causal_mean

        self._t = np.concatenate([self._t, obs.wrench_t_ns])[-200:]
        self._w = np.concatenate([self._w, obs.wrench_tcp])[-200:]
        return causal_mean(self._t, self._w, np.array([obs.t_ns]), self.window_ns)[0]

    def row(self, obs: Any, use_images: bool) -> Any:
        from irdp_data.frames import wrench_tcp_to_world
        from irdp_model.inference import ObsRow

        wrench = self.last_wrench_tcp = self.wrench_tcp(obs)
        if self.wrench_key == "wrench_world":
            wrench = wrench_tcp_to_world(wrench[None], obs.tcp_quat_xyzw[None])[0]
        return ObsRow(self.image(obs.rgb) if use_images else None, obs.tcp_pos_m, obs.tcp_quat_xyzw, wrench)


# --------------------------------------------------------------------------------------------
# One trial


@dataclass
class Trial:
    seed: int
    success: bool
    failure: bool
    reason: str
    steps: int
    duration_s: float
    max_force_n: float  # largest noise-free contact force of the trial
    latency_ms: list[float] = field(default_factory=list)  # policy time per control step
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

    def summary(self) -> dict[str, Any]:
        lat = np.asarray(self.latency_ms) if self.latency_ms else np.zeros(1)
        return {
            "seed": self.seed,
            "success": self.success,
            "failure": self.failure,
            "reason": self.reason,
            "steps": self.steps,
            "duration_s": round(self.duration_s, 3),
            "max_force_n": round(self.max_force_n, 3),
            "latency_ms_mean": round(float(lat.mean()), 3),
            "latency_ms_p99": round(float(np.percentile(lat, 99)), 3),
        }


class ServedRunner:
    """A running irdp-serve in the place of an in-process runner (reset / act / attention)."""

    def __init__(self, client: Any) -> None:
        self.client = client
        self.info = client.hello()
        self.use_images = bool(self.info["policy"]["use_images"])
        self.attention: list[Any] = []  # the server does not send attention

    def reset(self, seed: int | None = None) -> None:
        self.client.reset(seed)

    def act(self, row: Any) -> Any:
        return self.client.act(row)


def run_trial(env: Any, runner: Any, adapter: ObservationAdapter, seed: int, keep_frames: bool = False) -> Trial:
    """One episode of `env` from `seed`, driven by `runner` (in-process, or a ServedRunner) until
    the task's success or failure rule fires."""
    from scipy.spatial.transform import Rotation

    obs = env.reset(seed)
    runner.reset(seed)
    adapter.reset()
    use_images = runner.use_images if isinstance(runner, ServedRunner) else runner.policy.config.window.use_images
    lat, t_s, f_world, refreshed, frames = [], [], [], [], []
    f_t, f_n, true_f = [], [], []
    pos, quat, w_tcp = [], [], []
    res = None
    while True:
        row = adapter.row(obs, use_images)
        rot = Rotation.from_quat(obs.tcp_quat_xyzw)
        t_s.append(obs.t_ns / 1e9)
        w_tcp.append(adapter.last_wrench_tcp)
        f_world.append(rot.apply(adapter.last_wrench_tcp[:3]))
        f_t.append(obs.wrench_t_ns / 1e9)
        f_n.append(np.linalg.norm(rot.apply(obs.wrench_tcp[:, :3]), axis=1))
        pos.append(obs.tcp_pos_m)
        quat.append(obs.tcp_quat_xyzw)
        if keep_frames:
            frames.append(obs.rgb)
        t0 = time.perf_counter()
        target = runner.act(row)
        lat.append(1000 * (time.perf_counter() - t0))
        refreshed.append(target.refreshed)
        res = env.step(target.pos_m, target.quat_xyzw)
        true_f.append(res.max_force_n)
        obs = res.obs
        if res.done:
            break
    trial = Trial(
        seed,
        bool(res.success),
        bool(res.failure),
        res.reason,
        len(lat),
        obs.t_ns / 1e9,
        float(max(true_f)),
        latency_ms=lat,
        t_s=np.asarray(t_s),
        force_world=np.asarray(f_world),
        force_500hz_t_s=np.concatenate(f_t),
        force_500hz_n=np.concatenate(f_n),
        true_force_n=np.asarray(true_f),
        frames=frames,
        tcp_pos_m=np.asarray(pos),
        tcp_quat_xyzw=np.asarray(quat),
        wrench_tcp=np.asarray(w_tcp),
        attention=list(runner.attention),
        refreshed=refreshed,
    )
    return trial


def dataset_rows(trial: Trial, stiffness: StiffnessParams | None = None) -> dict[str, np.ndarray]:
    """A rollout (run with keep_frames) in the dataset's layout, so the viewer draws it like a demonstration.

    `stiffness`: the training dataset's adaptive-stiffness parameters (its root attribute
    `stiffness_params`), so k_adp and the virtual target are the ones its demonstrations have;
    None: the ingest's defaults.
    """
    from irdp_data.compliance import adaptive_stiffness, virtual_target
    from irdp_data.frames import wrench_tcp_to_world

    pos, quat = trial.tcp_pos_m, trial.tcp_quat_xyzw
    w_world = wrench_tcp_to_world(trial.wrench_tcp, quat)
    k = adaptive_stiffness(w_world[:, :3], stiffness or StiffnessParams())
    return {
        "timestamp": trial.t_s,
        "camera0_rgb": np.stack(trial.frames),
        "tcp_pos": pos,
        "tcp_quat": quat,
        "wrench_tcp": trial.wrench_tcp,
        "wrench_world": w_world,
        "stiffness": k,
        "virtual_target": virtual_target(pos, w_world[:, :3], k),
    }


# --------------------------------------------------------------------------------------------
# Figures (matplotlib object API on the Agg canvas: no display, no global state)


def _figure(w_in: float, h_in: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in))
    FigureCanvasAgg(fig)
    return fig


def plot_wrench(trial: Trial, limit_n: float | None, path: Path, title: str) -> Path:
    """|F| of every sensor sample, the noise-free maximum per period, the 10 Hz world force, the limit."""
    fig = _figure(7.5, 4.2)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(trial.force_500hz_t_s, trial.force_500hz_n, lw=0.6, color="0.55", label="|F| sensor (500 Hz)")
    ax1.step(
        trial.t_s + 0.1,
        trial.true_force_n,
        where="pre",
        lw=1.2,
        color="tab:purple",
        label="max |F| per step (noise-free)",
    )
    if limit_n is not None:
        ax1.axhline(limit_n, color="tab:red", ls="--", lw=1.0, label=f"failure limit {limit_n:g} N")
    ax1.set_ylabel("force [N]")
    ax1.legend(fontsize=7, loc="upper left")
    for j, (name, color) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:blue"))):
        ax2.plot(trial.t_s, trial.force_world[:, j], color=color, lw=1.0, label=f"F{name} world (policy input, 10 Hz)")
    for t, r in zip(trial.t_s, trial.refreshed):
        if r:
            ax2.axvline(t, color="0.85", lw=0.6, zorder=0)
    ax2.set_xlabel("time [s] (grey lines: slow-loop refresh)")
    ax2.set_ylabel("force [N]")
    ax2.legend(fontsize=7, loc="upper left")
    outcome = "success" if trial.success else "failure"
    fig.suptitle(f"{title} seed {trial.seed}: {outcome} ({trial.reason})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def image_strip(trials: list[Trial], path: Path, n_frames: int = 8) -> Path:
    """One row per selected rollout: n_frames camera frames evenly spread over the rollout."""
    import cv2

    rows = []
    for tr in trials:
        idx = np.linspace(0, len(tr.frames) - 1, n_frames).round().astype(int)
        row = np.concatenate([tr.frames[i] for i in idx], axis=1)
        band = np.empty((14, row.shape[1], 3), np.uint8)
        band[:] = (150, 230, 150) if tr.success else (235, 130, 130)  # green: success, red: failure
        rows.append(np.concatenate([band, row], axis=0))
        cv2.putText(
            rows[-1],
            f"seed {tr.seed} {'success' if tr.success else 'failure'}: {tr.reason}"[:80],
            (3, 11),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.35,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    width = max(r.shape[1] for r in rows)
    img = np.concatenate([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows], axis=0)
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return path


def smooth(values: np.ndarray, window: int = 10) -> np.ndarray:
    """Centred sliding mean (the paper smooths its attention curves with a window of 10), edges averaged over what exists."""
    values = np.asarray(values, np.float64)
    kernel = np.ones(max(1, min(window, len(values))))
    return np.convolve(values, kernel, mode="same") / np.convolve(np.ones_like(values), kernel, mode="same")


def plot_attention(trial: Trial, path: Path, title: str, window: int = 10) -> Path:
    """Paper Fig. attention: first-layer attention summed over visual and over force tokens, smoothed."""
    vis = np.array([a.visual for a in trial.attention])
    frc = np.array([a.force for a in trial.attention])
    fig = _figure(6.5, 3.0)
    ax = fig.subplots()
    t = trial.t_s[: len(vis)]
    for values, name, color in ((vis, "visual tokens", "tab:blue"), (frc, "force tokens", "tab:orange")):
        ax.plot(t, values, color=color, lw=0.6, alpha=0.35)
        ax.plot(t, smooth(values, window), color=color, lw=1.6, label=f"{name} (window {window})")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("summed attention weight")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    ax.set_title(f"{title}: first-layer cross-attention, mean over heads, queries, DDIM steps", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def write_rerun(trial: Trial, path: Path, recording_id: str, stiffness: StiffnessParams | None = None) -> Path:
    """The first rollout as a Rerun recording in the dataset layout (`viewer` draws it like a demo)."""
    from viewer.blueprint import dataset_blueprint
    from viewer.dataset_view import log_dataset_episode
    from viewer.session import record_to_file

    params = stiffness or StiffnessParams()
    rows = dataset_rows(trial, params)
    return record_to_file(
        path, recording_id, dataset_blueprint(True), lambda rec: log_dataset_episode(rec, rows, params)
    )


# --------------------------------------------------------------------------------------------
# The evaluation


def _checkpoint_scaled_decode(checkpoint: str | Path | None) -> bool:
    """Whether the checkpoint's training dataset had its JPEGs decoded scaled (the ingest
    configuration irdp-train stores in config.json); a checkpoint from before it stored one, or
    a served policy: scaled, what an ingest does by default now."""
    from irdp_data.ingest_config import stored_scaled_decode
    from irdp_data.live import ingest_config_from

    if checkpoint is None:
        return True
    try:
        return stored_scaled_decode(ingest_config_from(checkpoint))
    except ConfigError:  # none stored
        return True


def _dataset_settings(data: Path) -> dict[str, Any]:
    """Camera size, stored image size, wrench window, stiffness parameters and recorded seeds of a training dataset."""
    from irdp_data.ingest_config import stored_scaled_decode
    from irdp_data.store import open_dataset
    from viewer.dataset_view import stiffness_params_from_attrs

    ds = open_dataset(data)
    out: dict[str, Any] = {"seeds": set(), "stiffness": stiffness_params_from_attrs(ds.attrs)}
    if "camera0_rgb" in ds.arrays:
        h, w = ds.arrays["camera0_rgb"].shape[1:3]
        out["image_size"] = (int(w), int(h))
    eps = ds.attrs.get("episodes", [])
    ingest = ds.attrs.get("ingest_config", {})
    out["wrench_mean_s"] = float(ingest.get("wrench_mean_s", 0.0) or 0.0)
    out["jpeg_scaled_decode"] = stored_scaled_decode(ingest)
    out["camera_size"] = None if ingest.get("image_size") else out.get("image_size")
    out["seeds"] = {seed for seed in map(_recorded_seed, eps) if seed is not None}
    return out


def _recorded_seed(episode: dict[str, Any]) -> int | None:
    """The sim seed of a dataset episode, from its recording's `irdp_sim` metadata record. Datasets
    ingested before the ingest kept metadata fall back to the recorder's `<task>_<seed>` file name."""
    if "metadata" in episode:
        seed = (episode["metadata"].get("irdp_sim") or {}).get("seed")
        return int(seed) if seed not in (None, "") else None
    m = re.search(r"_(\d+)(\.mcap|\.bag)?$", str(episode.get("source", "")))
    return int(m.group(1)) if m else None


def results_markdown(summary: dict[str, Any]) -> str:
    """The results table of one evaluation (successes out of N) and the per-trial rows."""
    s = summary
    lines = [
        f"# {s['method']} on {s['task']}",
        "",
        "| Method | Task | Success | Force-limit failures | Time-outs | Mode | Policy step p99 [ms] (wall) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
        f"| {s['method']} | {s['task']} | {s['n_success']}/{s['n_trials']} | {s['n_failure_force']} | {s['n_timeout']} | "
        f"{s['mode']} | {s['p99_latency_ms']:.1f} |",
        "",
        f"Checkpoint `{s['checkpoint']}` (step {s['checkpoint_step']}), seeds {s['seeds'][0]}..{s['seeds'][-1]}, "
        f"h_e = {s['exec_horizon']}, l = {s['latency_steps']}.",
        "",
        "| Seed | Outcome | Reason | Steps | Max force [N] |",
        "| --- | --- | --- | --- | --- |",
    ]
    for t in s["trials"]:
        lines.append(
            f"| {t['seed']} | {'success' if t['success'] else 'failure'} | {t['reason']} | {t['steps']} | {t['max_force_n']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def _policy_facts(
    checkpoint: str | Path | None, cfg: EvalConfig, server: str | None, device: str
) -> tuple[Any, dict[str, Any]]:
    """(runner, what the evaluation needs to know of the policy), in-process or from the server."""
    from irdp_model.inference import make_runner

    if server is not None:
        from irdp_model.client import PolicyClient

        if cfg.inference.fast_path != "none":
            raise ConfigError("--fast-path: not with --server (the server's runner runs the policy)")
        runner = ServedRunner(PolicyClient(server, timeout_s=30.0))
        info = runner.info
        inf = info["inference"]
        mine = {k: getattr(cfg.inference, k) for k in ("mode", "exec_horizon", "latency_steps")}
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
    from irdp_model.policy import Policy

    if checkpoint is None:
        raise ConfigError("irdp-eval: expected --checkpoint (or --server)")
    policy = Policy.load(checkpoint, device)
    has_attention = bool(policy.model.attention_modules())
    runner = make_runner(policy, cfg.inference)
    return runner, {
        "wrench_key": policy.config.window.wrench_key,
        "variant": policy.config.variant,
        "step": policy.step,
        "mode": runner.loop,
        "checkpoint": str(checkpoint),
        "server": None,
        # the attention figure's own runner: recording the weights changes the arithmetic
        "attention_runner": make_runner(policy, replace(cfg.inference, record_attention=True))
        if cfg.plots and has_attention
        else None,
    }


def evaluate(
    checkpoint: str | Path | None,
    cfg: EvalConfig,
    out: str | Path,
    data: str | Path | None = None,
    progress: bool = True,
    device: str = "cpu",
    server: str | None = None,
) -> dict[str, Any]:
    """Run `cfg.trials` trials of the checkpoint (or of the policy a running irdp-serve at `server`
    holds) in `cfg.task`; write OUT's files; return the summary."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch
    from tqdm import tqdm

    from pipelines.sim.env import make_env

    out = Path(out)
    runner, facts = _policy_facts(checkpoint, cfg, server, device)
    settings = _dataset_settings(Path(data)) if data is not None else {"seeds": set()}
    clash = settings["seeds"] & set(cfg.seeds)
    if clash:
        raise ConfigError(
            f"--seed-base: evaluation seeds overlap the recorded seeds of {data} (e.g. {min(clash)}); choose another --seed-base"
        )
    camera = cfg.camera_size or settings.get("camera_size") or settings.get("image_size") or (128, 128)
    image_size = cfg.image_size or settings.get("image_size")
    wrench_mean_s = settings.get("wrench_mean_s", cfg.wrench_mean_s) if data is not None else cfg.wrench_mean_s
    mode = facts["mode"]
    env = make_env(cfg.task, seed=cfg.seeds[0], image_size=camera)
    scaled = settings.get("jpeg_scaled_decode", _checkpoint_scaled_decode(checkpoint))
    adapter = ObservationAdapter(facts["wrench_key"], image_size, cfg.jpeg_quality, wrench_mean_s, scaled)
    method = cfg.method or facts["variant"]
    limit = getattr(env.task, "force_limit_n", None)
    if cfg.max_seconds is not None:  # the env reads the limit from its task object at every step
        env.task.max_duration_s = min(env.task.max_duration_s, cfg.max_seconds)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.plots:
        (out / "wrench").mkdir(exist_ok=True)
    trials: list[Trial] = []
    attended: Trial | None = None  # the first seed again, its attention recorded
    torch_threads = torch.get_num_threads()
    bar = tqdm(cfg.seeds, desc=f"eval {method} {cfg.task}", unit="trial", disable=not progress, dynamic_ncols=True)
    try:
        for n, seed in enumerate(bar):
            tr = run_trial(env, runner, adapter, seed, keep_frames=cfg.plots or cfg.rerun)
            if cfg.plots:
                plot_wrench(tr, limit, out / "wrench" / f"trial_{n:03d}.png", f"{method} / {cfg.task}")
            if n == 0 and cfg.rerun:
                write_rerun(tr, out / "rollout.rrd", f"irdp-eval-{method}-{cfg.task}-{seed}", settings.get("stiffness"))
            if n == 0 and facts.get("attention_runner") is not None:
                attended = run_trial(env, facts["attention_runner"], adapter, seed)
                plot_attention(attended, out / "attention.png", f"{method} / {cfg.task} seed {seed}")
            if not cfg.plots or n >= 4 * cfg.strip_trials:  # frames only of trials the strip may show
                tr.frames = []
            trials.append(tr)
            bar.set_postfix(success=f"{sum(t.success for t in trials)}/{len(trials)}")
    finally:
        bar.close()
        env.close()
    if cfg.plots:
        picked = [t for t in trials if t.success and t.frames][:1] + [t for t in trials if not t.success and t.frames][
            :1
        ]
        picked += [t for t in trials if t.frames and t not in picked][: max(0, cfg.strip_trials - len(picked))]
        if picked:
            image_strip(sorted(picked, key=lambda t: t.seed), out / "strip.png")
    lat = np.concatenate([np.asarray(t.latency_ms) for t in trials])
    summary = {
        "method": method,
        "task": cfg.task,
        "checkpoint": facts["checkpoint"],
        "checkpoint_step": facts["step"],
        "variant": facts["variant"],
        "server": facts["server"],
        "mode": mode,
        "exec_horizon": cfg.inference.exec_horizon,
        "latency_steps": cfg.inference.latency_steps,
        "fast_path": cfg.inference.fast_path,
        "n_trials": len(trials),
        "n_success": sum(t.success for t in trials),
        "n_failure_force": sum(t.failure and "force" in t.reason for t in trials),
        "n_timeout": sum(t.failure and "time limit" in t.reason for t in trials),
        "seeds": cfg.seeds,
        "camera_size": list(camera),
        "image_size": list(image_size) if image_size else None,
        "wrench_mean_s": wrench_mean_s,
        "mean_latency_ms": float(lat.mean()),
        "p99_latency_ms": float(np.percentile(lat, 99)),
        "torch_threads": torch_threads,
        "config": {k: v for k, v in asdict(cfg).items()},
        "trials": [t.summary() for t in trials],
        "attention_first_trial": {  # the attention figure's data (transformer models, with plots)
            "t_s": attended.t_s[: len(attended.attention)].round(3).tolist() if attended else [],
            "visual": [round(a.visual, 5) for a in attended.attention] if attended else [],
            "force": [round(a.force, 5) for a in attended.attention] if attended else [],
        },
    }
    (out / "results.json").write_text(json.dumps(summary, indent=1, default=list))
    (out / "results.md").write_text(results_markdown(summary))
    return summary


# --------------------------------------------------------------------------------------------
# CLI


_EVAL_FLAGS = (
    "task",
    "trials",
    "seed_base",
    "method",
    "camera_size",
    "image_size",
    "wrench_mean_s",
    "max_seconds",
    "plots",
    "rerun",
)
INFERENCE_FLAGS = ("mode", "exec_horizon", "latency_steps", "fast_path")  # the InferenceConfig fields given as flags


def build_parser() -> argparse.ArgumentParser:
    from irdp_data.config import add_config_flags, add_config_options

    p = argparse.ArgumentParser(
        prog="irdp-eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--checkpoint", default=None, help="checkpoint folder (e.g. runs/flip/last); not with --server")
    p.add_argument(
        "--server",
        default=None,
        metavar="ENDPOINT",
        help="run the policy of a running irdp-serve instead, e.g. tcp://127.0.0.1:5555",
    )
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument(
        "--data", type=Path, default=None, help="the training dataset: camera/image size, wrench window, recorded seeds"
    )
    add_config_options(p, "EvalConfig's fields, the inference ones in a section `inference:`")
    add_config_flags(p, EvalConfig, _EVAL_FLAGS)
    add_config_flags(p, InferenceConfig, INFERENCE_FLAGS, section="inference")
    p.add_argument("--threads", type=int, default=0, help="torch threads (default 0: torch's default)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads: no spinning threads on a shared CPU
    os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco loads (the task registry imports it)
    args = build_parser().parse_args(argv)

    def body() -> int:
        from irdp_data.config import config_from_args
        from pipelines.sim.tasks import get_task

        cfg = config_from_args(EvalConfig, args)
        get_task(cfg.task)
        if (args.checkpoint is None) == (args.server is None):
            raise ConfigError("irdp-eval: expected exactly one of --checkpoint and --server")
        if args.threads > 0:
            import torch

            torch.set_num_threads(args.threads)
        s = evaluate(args.checkpoint, cfg, args.out, data=args.data, progress=not args.no_progress, server=args.server)
        print(
            f"{s['method']} on {s['task']}: {s['n_success']}/{s['n_trials']} successes "
            f"({s['n_failure_force']} force-limit failures, {s['n_timeout']} time-outs); {args.out / 'results.md'}"
        )
        return 0

    return guarded(body)


if __name__ == "__main__":
    sys.exit(main())
