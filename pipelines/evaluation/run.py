"""The evaluation: the policy (in-process or served), the task's env, the trials, the files in OUT."""

from __future__ import annotations

import logging
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

from irdp_data.errors import ConfigError, StageError
from pipelines.evaluation.config import EvalConfig
from pipelines.evaluation.latency import Latency, parse_latency
from pipelines.evaluation.observation import ObservationAdapter
from pipelines.evaluation.report import TrialWriter, summarize, write_results
from pipelines.evaluation.trial import Trial, apply_latency, run_trial

__all__ = ["evaluate", "policy_facts", "make_task_env", "measure_latency"]

log = logging.getLogger(__name__)


def policy_facts(
    checkpoint: str | Path | None, cfg: EvalConfig, server: str | None, device: str
) -> tuple[Any, dict[str, Any]]:
    """(runner, what the evaluation needs to know of the policy), in-process or from the server."""
    if server is not None:
        from pipelines.evaluation.served import connect

        return connect(server, cfg.inference, cfg.server_timeout_s)
    from irdp_model.inference import make_runner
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


def make_task_env(cfg: EvalConfig, camera: tuple[int, int]) -> Any:
    """The task's env at the camera size, in cfg.variant, with a push per seed when cfg.disturb."""
    from pipelines.sim.disturb import DisturbanceConfig
    from pipelines.sim.env import make_env

    disturb = DisturbanceConfig() if cfg.disturb else None
    env = make_env(cfg.task, seed=cfg.seeds[0], image_size=camera, variant=cfg.variant, disturb=disturb)
    if cfg.max_seconds is not None:  # the env reads the limit from its task object at every step
        env.task.max_duration_s = min(env.task.max_duration_s, cfg.max_seconds)
    return env


def measure_latency(env: Any, runner: Any, adapter: ObservationAdapter, seed: int, exec_horizon: int) -> Latency:
    """This machine's compute times of the policy: medians over a short rollout at no latency of the
    fast steps and of the refreshes (less a fast step), the first refresh (warm-up) left out."""
    import numpy as np

    tr = run_trial(env, runner, adapter, seed, max_steps=4 * exec_horizon)
    ms = np.asarray(tr.latency_ms)
    refresh = np.asarray(tr.refreshed)
    fast = float(np.median(ms[~refresh])) if (~refresh).any() else 0.0
    slow = ms[refresh][1:] if refresh.sum() > 1 else ms[refresh]
    return Latency(round(max(0.0, float(np.median(slow)) - fast), 1), round(fast, 1))


def _setup(
    checkpoint: str | Path | None, cfg: EvalConfig, data: str | Path | None, facts: dict[str, Any]
) -> dict[str, Any]:
    """The observation settings from the dataset (or the checkpoint and defaults), checked against the seeds."""
    from pipelines.evaluation.settings import checkpoint_scaled_decode, dataset_settings

    settings = dataset_settings(Path(data)) if data is not None else {"seeds": set()}
    clash = settings["seeds"] & set(cfg.seeds)
    if clash:
        raise ConfigError(
            f"--seed-base: evaluation seeds overlap the recorded seeds of {data} (e.g. {min(clash)}); choose another --seed-base"
        )
    image_size = cfg.image_size or settings.get("image_size")
    wrench_mean_s = settings.get("wrench_mean_s", cfg.wrench_mean_s) if data is not None else cfg.wrench_mean_s
    scaled = settings.get("jpeg_scaled_decode", checkpoint_scaled_decode(checkpoint))
    return {
        "camera": cfg.camera_size or settings.get("camera_size") or settings.get("image_size") or (128, 128),
        "image_size": image_size,
        "wrench_mean_s": wrench_mean_s,
        "adapter": ObservationAdapter(facts["wrench_key"], image_size, cfg.jpeg_quality, wrench_mean_s, scaled),
        "method": cfg.method or facts["variant"],
        "stiffness": settings.get("stiffness"),
    }


def _trial_files(tr: Trial, n: int, cfg: EvalConfig, setup: dict[str, Any], out: Path, env: Any) -> None:
    """The figures and the recording of one finished trial."""
    from pipelines.evaluation.plots import plot_wrench

    if cfg.plots:
        limit = getattr(env.task, "force_limit_n", None)
        plot_wrench(tr, limit, out / "wrench" / f"trial_{n:03d}.png", f"{setup['method']} / {cfg.task}")
    if n == 0 and cfg.rerun:
        from pipelines.evaluation.rerun_out import write_rerun

        rec_id = f"irdp-eval-{setup['method']}-{cfg.task}-{tr.seed}"
        write_rerun(tr, out / "rollout.rrd", rec_id, setup["stiffness"])


def _attention_trial(env: Any, runner: Any, setup: dict[str, Any], seed: int, out: Path, title: str) -> Trial:
    """The first seed again on the recording runner, for the attention figure (the scored trials stay incremental)."""
    from pipelines.evaluation.plots import plot_attention

    attended = run_trial(env, runner, setup["adapter"], seed, latency=setup["latency"])
    plot_attention(attended, out / "attention.png", f"{title} seed {seed}")
    return attended


def _run_trials(
    env: Any, runner: Any, cfg: EvalConfig, setup: dict[str, Any], facts: dict[str, Any], out: Path, progress: bool
) -> tuple[list[Trial], Trial | None]:
    """Every seed's trial, each written to OUT/trials.jsonl as it finishes; a dead server stops the run
    with the trial it was in."""
    from tqdm import tqdm

    from irdp_model.client import ServerError, ServerUnavailable

    writer, trials, attended = TrialWriter(out), [], None
    bar = tqdm(
        cfg.seeds, desc=f"eval {setup['method']} {cfg.task}", unit="trial", disable=not progress, dynamic_ncols=True
    )
    for n, seed in enumerate(bar):
        try:
            tr = run_trial(env, runner, setup["adapter"], seed, cfg.plots or cfg.rerun, setup["latency"])
        except (ServerUnavailable, ServerError) as err:
            raise StageError(
                f"irdp-eval: trial {n} (seed {seed}) stopped: {err}; {writer.count} finished trial(s) in {writer.path}"
            ) from None
        _trial_files(tr, n, cfg, setup, out, env)
        if n == 0 and facts.get("attention_runner") is not None:
            title = f"{setup['method']} / {cfg.task}"
            attended = _attention_trial(env, facts["attention_runner"], setup, seed, out, title)
        if not cfg.plots or n >= 4 * cfg.strip_trials:  # frames only of trials the strip may show
            tr.frames = []
        trials.append(tr)
        writer.write(tr)
        bar.set_postfix(success=f"{sum(t.success for t in trials)}/{len(trials)}")
    bar.close()
    return trials, attended


def _write_strip(trials: list[Trial], cfg: EvalConfig, out: Path) -> None:
    """strip.png: a success and a failure first, then the others with frames, in seed order."""
    from pipelines.evaluation.plots import image_strip

    with_frames = [t for t in trials if t.frames]
    picked = [t for t in with_frames if t.success][:1] + [t for t in with_frames if not t.success][:1]
    picked += [t for t in with_frames if t not in picked][: max(0, cfg.strip_trials - len(picked))]
    if picked:
        image_strip(sorted(picked, key=lambda t: t.seed), out / "strip.png")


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
    import numpy as np
    import torch

    from pipelines.evaluation.sensor import deploy, deployment

    out = Path(out)
    deployment(cfg, np.zeros(3))  # bad sensor flags or calibration file: refused before anything loads
    runner, facts = policy_facts(checkpoint, cfg, server, device)
    setup = _setup(checkpoint, cfg, data, facts)
    env, dep = deploy(make_task_env(cfg, setup["camera"]), cfg, setup["adapter"], setup["wrench_mean_s"])
    setup["deployment"] = dep.describe() if dep is not None else None
    try:
        latency = parse_latency(str(cfg.latency_ms))
        setup["measured"] = latency is None
        if latency is None:
            latency = measure_latency(env, runner, setup["adapter"], cfg.seeds[0], cfg.inference.exec_horizon)
            log.info("measured compute latency: slow %.1f ms, fast %.1f ms", latency.slow_ms, latency.fast_ms)
        apply_latency(runner, latency)  # a slow loop the chunk cannot cover is refused before OUT is touched
        setup["latency"], setup["torch_threads"] = latency, torch.get_num_threads()
        out.mkdir(parents=True, exist_ok=True)
        for name in ("results.json", "results.md"):  # an earlier run's summary must not pass for this run's
            (out / name).unlink(missing_ok=True)
        if cfg.plots:
            (out / "wrench").mkdir(exist_ok=True)
        trials, attended = _run_trials(env, runner, cfg, setup, facts, out, progress)
    finally:
        env.close()
    if cfg.plots:
        _write_strip(trials, cfg, out)
    summary = summarize(cfg, facts, setup, trials, attended)
    write_results(out, summary)
    return summary
