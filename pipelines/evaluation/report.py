"""What an evaluation writes: each trial as it finishes (trials.jsonl), the summary (results.json) and its table (results.md)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from pipelines.evaluation.config import EvalConfig
from pipelines.evaluation.latency import Latency
from pipelines.evaluation.trial import Trial

__all__ = ["TrialWriter", "summarize", "results_markdown", "write_results"]


class TrialWriter:
    """OUT/trials.jsonl: one line per finished trial, flushed, so a run stopped mid-way keeps its trials."""

    def __init__(self, out: Path) -> None:
        self.path = out / "trials.jsonl"
        self.path.write_text("")  # a new run's file: the trials of an earlier run in OUT are not this run's
        self.count = 0

    def write(self, trial: Trial) -> None:
        with open(self.path, "a") as f:
            f.write(json.dumps(trial.summary()) + "\n")
            f.flush()
        self.count += 1


def summarize(
    cfg: EvalConfig, facts: dict[str, Any], setup: dict[str, Any], trials: list[Trial], attended: Trial | None
) -> dict[str, Any]:
    """results.json's content: the policy, the settings, the counts and the per-trial rows."""
    lat = np.concatenate([np.asarray(t.latency_ms) for t in trials])
    latency: Latency = setup["latency"]
    return {
        "method": setup["method"],
        "task": cfg.task,
        "variant": facts["variant"],
        "task_variant": cfg.variant,
        "disturb": cfg.disturb,
        "checkpoint": facts["checkpoint"],
        "checkpoint_step": facts["step"],
        "server": facts["server"],
        "mode": facts["mode"],
        "exec_horizon": cfg.inference.exec_horizon,
        "latency_steps": cfg.inference.latency_steps,
        "compute_latency_ms": {"slow": latency.slow_ms, "fast": latency.fast_ms, "measured": setup["measured"]},
        "fast_path": cfg.inference.fast_path,
        "n_trials": len(trials),
        "n_success": sum(t.success for t in trials),
        "n_failure_force": sum(t.failure and "force" in t.reason for t in trials),
        "n_timeout": sum(t.failure and "time limit" in t.reason for t in trials),
        "seeds": cfg.seeds,
        "camera_size": list(setup["camera"]),
        "image_size": list(setup["image_size"]) if setup["image_size"] else None,
        "wrench_mean_s": setup["wrench_mean_s"],
        "sensor": setup.get("deployment"),  # the simulated wrist sensor and its correction (None: the clean wrench)
        "mean_latency_ms": float(lat.mean()),
        "p99_latency_ms": float(np.percentile(lat, 99)),
        "torch_threads": setup["torch_threads"],
        "config": dict(asdict(cfg).items()),
        "trials": [t.summary() for t in trials],
        "attention_first_trial": {  # the attention figure's data (transformer models, with plots)
            "t_s": attended.t_s[: len(attended.attention)].round(3).tolist() if attended else [],
            "visual": [round(a.visual, 5) for a in attended.attention] if attended else [],
            "force": [round(a.force, 5) for a in attended.attention] if attended else [],
        },
    }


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
        f"h_e = {s['exec_horizon']}, l = {s['latency_steps']}{_conditions(s)}.",
        "",
        "| Seed | Outcome | Reason | Steps | Max force [N] |",
        "| --- | --- | --- | --- | --- |",
    ]
    for t in s["trials"]:
        lines.append(
            f"| {t['seed']} | {'success' if t['success'] else 'failure'} | {t['reason']} | {t['steps']} | {t['max_force_n']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def _conditions(s: dict[str, Any]) -> str:
    """The non-default conditions of a run, for the table's caption ('' for a nominal run without latency)."""
    lat, parts = s["compute_latency_ms"], []
    if s["task_variant"] != "nominal":
        parts.append(f"task variant {s['task_variant']}")
    if s["disturb"]:
        parts.append("with disturbances")
    if s.get("sensor"):
        dep = s["sensor"]
        how = f"corrected by {Path(dep['ft_calibration_file']).name}" if dep["ft_calibration_file"] else "uncalibrated"
        parts.append(f"through a biased wrist sensor ({how})")
    if lat["slow"] or lat["fast"]:
        how = " (measured)" if lat["measured"] else ""
        parts.append(f"compute latency slow {lat['slow']:g} ms, fast {lat['fast']:g} ms{how}")
    return "".join(", " + p for p in parts)


def write_results(out: Path, summary: dict[str, Any]) -> None:
    (out / "results.json").write_text(json.dumps(summary, indent=1, default=list))
    (out / "results.md").write_text(results_markdown(summary))
