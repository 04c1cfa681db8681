"""Reproduce the paper's Tables I-IV in simulation: record, ingest, train every method, evaluate.

    python -m pipelines.reproduce --tasks box_flip --out results/                       # reduced (2-core CPU)
    python -m pipelines.reproduce --schedule full --tasks box_flip,switch_toggle,hole_insert --out results/

Stages, each skipped when its output is already complete (so an interrupted run continues where
it stopped; training resumes from its last checkpoint):
  record   `irdp-sim record` demonstrations, seeds 0..E-1         WORK/demos/<task>/
  ingest   `irdp-data ingest` into one Zarr dataset per task       WORK/data/<task>.zarr
  train    `irdp-train --variant <method>` per task and method     WORK/runs/<task>/<method>/
  eval     `irdp-eval` on held-out seeds (1000000 + i)             WORK/eval/<task>/<method>/
  tables   Tables I-IV in the paper's layout                        OUT/tables.md, OUT/results.json

Every stage runs in this process through the tool's own entry point (`main(argv)` of irdp-sim,
irdp-data, irdp-train; `pipelines.evaluate.evaluate`), with the argv a user would type written at
the top of its log WORK/logs/<stage>_<task>[_<method>].log, which also receives the stage's output;
each stage starts from torch's default thread count (train.threads / the evaluation's one thread
do not carry over) and its wall time is added to WORK/timings.json.

Methods are the training variants of `irdp_model.config.VARIANTS` that the tables use (DP is the
CNN U-Net baseline, RDP the tokenizer + latent diffusion baseline of irdp_model/rdp.py). With
`--methods`, the tables stage merges the new cells into OUT/results.json of an earlier run of the
same schedule (its other cells kept, both runs' commands and revisions recorded):

    python -m pipelines.reproduce --methods rdp --tasks box_flip,switch_toggle,hole_insert --out results/

Schedules:
  reduced  40 demos, the `reduced` preset (irdp_model/presets/reduced.yaml): a small network
           (2 layers x 128 wide, quarter-width ResNet-18 on the whole 48x48 image: no random
           crop, which would hide where the switch or hole is), one observation step (h_o = 1:
           with the pose history the policies copy their own motion instead of looking) and
           sample-prediction (with v-prediction the fast loop's rows jump in contact; all three
           measured in results/README.md); 2000 training steps at batch 16, 40 trials per method
           (two sets of 20 seeds); sized for the shared 2-core machine
  full     40 demos, the `default` preset at its 3000 steps (use `--preset paper` for the
           paper's network), 20 trials per method, as the paper; for a GPU
Both inject one teacher error per task (docs/sim.md), so that the demonstrations hold the
recovery from a mistake the learned policies make: box_flip `on_top` in half of them (the
approach runs onto the top of the box and arcs back), switch_toggle `overpress` in all (pressing
on after the snap, then letting off), hole_insert `touch_off` in half (the first touch 3-6 mm
further off, corrected by feel).
Table IV has a row for each diffusion parameterisation (eps, sample, v); the one that is the
schedule's own (sample for reduced, v for the presets) repeats Ours' setting.
Heavy files (demos, datasets, checkpoints) go to --work (default runs/reproduce); OUT receives
only the tables, the per-method results and the exact command with the git revision.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from irdp_data.errors import StageError

__all__ = [
    "TABLES",
    "SCHEDULES",
    "Schedule",
    "Table",
    "ReproduceConfig",
    "methods_for",
    "render_tables",
    "successes_per_set",
    "main",
]

NOT_YET_RUN = "not yet run"
EVAL_SEED_BASE = 1_000_000  # evaluation seeds; recordings use 0 .. episodes-1


@dataclass(frozen=True)
class Table:
    """One of the paper's tables: rows (label, method or None for a row this toolkit lacks) x tasks."""

    key: str
    caption: str
    tasks: tuple[str, ...]
    rows: tuple[tuple[str, str | None], ...]
    paper: dict[str, tuple[str, ...]]  # the paper's real-robot numbers, row label -> cells (for reference)


TABLES: tuple[Table, ...] = (
    Table(
        "I",
        "Success Rate Compared with Baseline Methods",
        ("box_flip", "switch_toggle", "hole_insert"),
        (("DP", "dp"), ("RDP", "rdp"), ("ImplicitRDP (Ours)", "implicitrdp")),
        {
            "DP": ("0/20", "8/20", "0/20"),
            "RDP": ("16/20", "10/20", "5/20"),
            "ImplicitRDP (Ours)": ("18/20", "18/20", "8/20"),
        },
    ),
    Table(
        "II",
        "Comparison between Open-loop and Closed-loop Control",
        ("box_flip", "switch_toggle"),
        (
            ("ImplicitRDP w.o. SSL and VRR", "no_ssl_no_vrr"),
            ("ImplicitRDP w.o. SSL", "no_ssl"),
            ("ImplicitRDP (Ours)", "implicitrdp"),
        ),
        {
            "ImplicitRDP w.o. SSL and VRR": ("6/20", "5/20"),
            "ImplicitRDP w.o. SSL": ("4/20", "15/20"),
            "ImplicitRDP (Ours)": ("18/20", "18/20"),
        },
    ),
    Table(
        "III",
        "Comparison of Different Auxiliary Tasks",
        ("box_flip", "switch_toggle"),
        (("None", "aux_none"), ("Force Prediction", "aux_force"), ("Virtual Target Prediction (Ours)", "implicitrdp")),
        {
            "None": ("6/20", "6/20"),
            "Force Prediction": ("8/20", "10/20"),
            "Virtual Target Prediction (Ours)": ("18/20", "18/20"),
        },
    ),
    Table(
        "IV",
        "Ablation Study on Learning Stability",
        ("box_flip", "switch_toggle"),
        (
            ("ImplicitRDP (ε-prediction)", "eps"),
            ("ImplicitRDP (sample-prediction)", "sample"),
            ("ImplicitRDP (v-prediction)", "vpred"),
            ("ImplicitRDP (6D Rotation)", "rot6d"),
            ("ImplicitRDP (Ours)", "implicitrdp"),
        ),
        {
            "ImplicitRDP (ε-prediction)": ("9/20", "18/20"),
            "ImplicitRDP (sample-prediction)": ("7/20", "14/20"),
            "ImplicitRDP (6D Rotation)": ("16/20", "12/20"),
            "ImplicitRDP (Ours)": ("18/20", "18/20"),
        },
    ),
)

TASK_TITLES = {"box_flip": "Box Flipping", "switch_toggle": "Switch Toggling", "hole_insert": "Hole Inserting"}


@dataclass(frozen=True)
class Schedule:
    """How much work each stage does."""

    episodes: int  # demonstrations recorded per task
    image_size: str  # camera WIDTHxHEIGHT of the recordings (and of the evaluation renders)
    preset: str  # irdp-train preset
    max_steps: int | None  # training steps per method (None: the preset's)
    batch_size: int | None  # None: the preset's
    trials: int  # evaluation trials per method and task
    # injected teacher errors per task (irdp-sim record --perturb PROB --perturb-kinds KINDS), so that
    # the demonstrations hold the recoveries a person's would: task -> (chance per episode, kinds)
    teacher_errors: tuple[tuple[str, float, str], ...] = ()

    def record_flags(self, task: str) -> list[str]:
        return [
            f
            for t, prob, kinds in self.teacher_errors
            if t == task
            for f in ("--perturb", str(prob), "--perturb-kinds", kinds)
        ]


# Each chosen alone on validation seeds 900000-199 against the same schedule without it (results/README.md):
# box_flip on_top 192/200 vs 181/200, switch_toggle overpress in every demonstration 188/200 (in half 182/200)
# vs 167/200, hole_insert touch_off 199/200 vs 192/200
TEACHER_ERRORS = (("box_flip", 0.5, "on_top"), ("switch_toggle", 1.0, "overpress"), ("hole_insert", 0.5, "touch_off"))
SCHEDULES: dict[str, Schedule] = {
    # the network, observations and sample-prediction are the `reduced` preset's (irdp_model/presets/reduced.yaml),
    # so that the variants (eps, vpred, ...) layer on them; --set overrides would win over a variant
    "reduced": Schedule(
        episodes=40,
        image_size="96x96",
        preset="reduced",
        max_steps=2000,
        batch_size=16,
        trials=40,
        teacher_errors=TEACHER_ERRORS,
    ),
    "full": Schedule(
        episodes=40,
        image_size="128x128",
        preset="default",
        max_steps=None,
        batch_size=None,
        trials=20,
        teacher_errors=TEACHER_ERRORS,
    ),
}


def methods_for(task: str, only: list[str] | None = None) -> list[str]:
    """The methods the tables need for `task`, in table order (optionally restricted to `only`)."""
    out: list[str] = []
    for table in TABLES:
        if task in table.tasks:
            out += [m for _, m in table.rows if m is not None and m not in out]
    return [m for m in out if only is None or m in only]


# --------------------------------------------------------------------------------------------
# Stages


def _add_time(work: Path, key: str, seconds: float) -> None:
    """Accumulate the wall time of a stage in WORK/timings.json (across resumed invocations).

    Locked: invocations for different tasks may share WORK and finish stages at the same time.
    """
    import fcntl

    path = work / "timings.json"
    with open(work / ".timings.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        times = json.loads(path.read_text()) if path.is_file() else {}
        times[key] = round(times.get(key, 0.0) + seconds, 1)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(times, indent=1, sort_keys=True))
        os.replace(tmp, path)


# The stages call the tools' own entry points in this process (no subprocess): `main(argv)` of
# irdp-sim, irdp-data and irdp-train, the same argv a user would type (written to the log).
_TOOLS = {
    "irdp-sim": "pipelines.sim.cli",
    "irdp-data": "irdp_data.cli",
    "irdp-train": "irdp_model.train",
}


@contextlib.contextmanager
def _output_to(f: Any) -> Iterator[None]:
    """Send this process's stdout and stderr, Python's and the file descriptors' (C libraries,
    tqdm), to the open log `f` for the duration of a stage."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    try:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        with contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
            yield
    finally:
        f.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])


@functools.cache
def _default_threads() -> int:
    """torch's thread count before any stage set one (the first stage asks, before it runs)."""
    import torch

    return torch.get_num_threads()


@contextlib.contextmanager
def _stage_threads() -> Iterator[None]:
    """Each stage starts with torch's default thread count, as a fresh process would, and a stage
    that sets its own (train.threads, the evaluation's one thread) does not leak into the next."""
    import torch

    torch.set_num_threads(_default_threads())
    try:
        yield
    finally:
        torch.set_num_threads(_default_threads())


def _run(tool: str, argv: list[str], log: Path, work: Path, key: str) -> None:
    """Run one toolkit command in this process, its output appended to `log`; a failure stops the pipeline."""
    import gc
    import importlib
    import shlex

    main = importlib.import_module(_TOOLS[tool]).main
    log.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(log, "a") as f:
        f.write(f"$ {tool} {shlex.join(argv)}\n")
        f.flush()
        with _output_to(f), _stage_threads():
            try:
                rc = main(argv)
            except SystemExit as exc:  # argparse refusing the argv
                rc = exc.code if isinstance(exc.code, int) else 2
    gc.collect()  # the stage's datasets, models and environments go before the next stage builds its own
    _add_time(work, key, time.perf_counter() - t0)
    if rc != 0:
        raise StageError(f"{tool} failed with exit {rc} (log: {log}): {tool} {shlex.join(argv)}")


def _record(task: str, sched: Schedule, work: Path, jobs: int) -> Path:
    demos = work / "demos" / task
    summary = demos / "summary.json"
    if summary.is_file() and len(json.loads(summary.read_text())) >= sched.episodes:
        return demos
    _run(
        "irdp-sim",
        [
            "record",
            "--task",
            task,
            "--episodes",
            str(sched.episodes),
            "--out",
            str(demos),
            "--image-size",
            sched.image_size,
            "--jobs",
            str(jobs),
            "--overwrite",
            *sched.record_flags(task),
        ],
        work / "logs" / f"record_{task}.log",
        work,
        f"record/{task}",
    )
    return demos


def _ingest(task: str, sched: Schedule, work: Path, demos: Path) -> Path:
    from irdp_data.errors import IrdpError
    from irdp_data.store import open_dataset

    data = work / "data" / f"{task}.zarr"
    if data.exists():
        try:
            if open_dataset(data).n_episodes >= sched.episodes:
                return data
        except IrdpError:  # not readable as a dataset yet: ingest reports what is wrong with it
            pass
    # ingest skips sources already stored (same sha256), so a partial dataset is completed
    files = sorted(str(p) for p in demos.glob(f"{task}_*.mcap"))[: sched.episodes]
    _run(
        "irdp-data",
        ["ingest", *files, "--out", str(data), "--no-progress"],
        work / "logs" / f"ingest_{task}.log",
        work,
        f"ingest/{task}",
    )
    return data


def _train_done(run: Path, max_steps: int | None) -> bool:
    meta = run / "last" / "config.json"
    if not meta.is_file():
        return False
    info = json.loads(meta.read_text())
    target = max_steps if max_steps is not None else info["config"]["train"]["max_steps"]
    return int(info.get("step", 0)) >= int(target)


def _train(task: str, method: str, sched: Schedule, work: Path, data: Path, preset: str) -> Path:
    run = work / "runs" / task / method
    if _train_done(run, sched.max_steps):
        return run / "last"
    cmd = [
        "--data",
        str(data),
        "--out",
        str(run),
        "--preset",
        preset,
        "--variant",
        method,
        "--no-progress",
    ]
    if sched.max_steps is not None:
        cmd += ["--max-steps", str(sched.max_steps)]
    if sched.batch_size is not None:
        cmd += ["--batch-size", str(sched.batch_size)]
    if (run / "last").exists() or (run / "at" / "last").exists():  # at/: RDP's first stage
        cmd.append("--resume")
    _run("irdp-train", cmd, work / "logs" / f"train_{task}_{method}.log", work, f"train/{task}/{method}")
    return run / "last"


def _evaluate(
    task: str, method: str, sched: Schedule, work: Path, ckpt: Path, data: Path, trials: int
) -> dict[str, Any]:
    from pipelines.evaluate import EvalConfig, evaluate

    out = work / "eval" / task / method
    res_file = out / "results.json"
    if res_file.is_file():
        res = json.loads(res_file.read_text())
        if res.get("n_trials") == trials and res.get("checkpoint_step") == _step(ckpt):
            return res
    import torch

    cfg = EvalConfig(task=task, trials=trials, seed_base=EVAL_SEED_BASE, method=method)
    t0 = time.perf_counter()
    with _stage_threads():
        torch.set_num_threads(1)  # the evaluation shares the CPU with training: one thread, no oversubscription
        res = evaluate(ckpt, cfg, out, data=data, progress=True)
    _add_time(work, f"eval/{task}/{method}", time.perf_counter() - t0)
    return res


def _step(ckpt: Path) -> int:
    return int(json.loads((ckpt / "config.json").read_text()).get("step", 0))


# --------------------------------------------------------------------------------------------
# Tables


OURS = "implicitrdp"  # every table compares its other rows against this method's cell


def fisher_p(successes_a: int, trials_a: int, successes_b: int, trials_b: int) -> float:
    """Two-sided Fisher exact p of two success counts (the 2x2 table of a comparison the paper makes)."""
    from scipy.stats import fisher_exact

    table = [[successes_a, trials_a - successes_a], [successes_b, trials_b - successes_b]]
    return float(fisher_exact(table, alternative="two-sided").pvalue)


def _cell(results: dict[str, dict[str, Any]], task: str, method: str | None) -> str:
    """'n/N (force-limit failures / time-outs)'; on every row but ImplicitRDP's also the Fisher p against it."""
    if method is None:
        return NOT_YET_RUN
    res = results.get(task, {}).get(method)
    if res is None:
        return "—"
    cell = f"{res['n_success']}/{res['n_trials']}"
    if "n_failure_force" in res:
        cell += f" ({res['n_failure_force']} / {res.get('n_timeout', 0)})"
    ours = results.get(task, {}).get(OURS)
    if method != OURS and ours is not None:
        p = fisher_p(res["n_success"], res["n_trials"], ours["n_success"], ours["n_trials"])
        cell += f", p {p:.2g}"
    return cell


SET_SIZE = 20  # the paper's trials per cell: the counts per set of this many seeds


def successes_per_set(res: dict[str, Any]) -> list[int]:
    """Successes in each consecutive set of SET_SIZE seeds of an evaluation's trials; a summary read
    back from results.json carries them as `successes_per_20`."""
    if "successes_per_20" in res:
        return list(res["successes_per_20"])
    ok = [bool(t["success"]) for t in sorted(res.get("trials", []), key=lambda t: t["seed"])]
    return [sum(ok[i : i + SET_SIZE]) for i in range(0, len(ok) - SET_SIZE + 1, SET_SIZE)]


def render_tables(results: dict[str, dict[str, Any]]) -> str:
    """Markdown of Tables I-IV; `results[task][method]` holds evaluation summaries (n_success, n_trials).

    A cell: successes/trials, in brackets the force-limit failures / time-outs, and on every row but
    ImplicitRDP's the two-sided Fisher exact p of its comparison with ImplicitRDP's cell. Under Table I,
    ImplicitRDP's successes per set of 20 seeds.
    """
    lines: list[str] = []
    for t in TABLES:
        lines += [f"### Table {t.key}: {t.caption}", ""]
        lines.append("| Method | " + " | ".join(TASK_TITLES[x] for x in t.tasks) + " |")
        lines.append("| --- |" + " --- |" * len(t.tasks))
        for label, method in t.rows:
            lines.append(f"| {label} | " + " | ".join(_cell(results, task, method) for task in t.tasks) + " |")
        lines += [
            "",
            "Paper (real robot, 20 trials): " + "; ".join(f"{k} " + " / ".join(v) for k, v in t.paper.items()),
            "",
        ]
        if t.key == "I":
            sets = {x: successes_per_set(results[x][OURS]) for x in t.tasks if OURS in results.get(x, {})}
            per_task = [f"{TASK_TITLES[x]} " + " + ".join(f"{n}/{SET_SIZE}" for n in v) for x, v in sets.items() if v]
            if per_task:
                lines += [f"ImplicitRDP (Ours) per set of {SET_SIZE} seeds, in seed order: " + "; ".join(per_task), ""]
    return "\n".join(lines)


def _git_revision() -> str:
    try:
        rev = subprocess.check_output(["git", "rev-parse", "HEAD"], text=True, stderr=subprocess.DEVNULL).strip()
        dirty = subprocess.call(["git", "diff", "--quiet", "HEAD"], stderr=subprocess.DEVNULL) != 0
        untracked = bool(subprocess.check_output(["git", "status", "--porcelain"], text=True).strip())
        return rev + (" (with uncommitted changes)" if dirty or untracked else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


ATTENTION_METHODS = (
    ("implicitrdp", "virtual target (ours)", "tab:green"),
    ("aux_force", "force prediction", "tab:purple"),
    ("aux_none", "no auxiliary task", "tab:gray"),
)


def plot_attention_comparison(task: str, results: dict[str, dict[str, Any]], path: Path) -> Path | None:
    """The paper's attention figure for Table III's methods: first-layer attention to visual (solid)
    and force (dashed) tokens over each method's first evaluation rollout, window 10."""
    from pipelines.evaluate import _figure, smooth

    series = [
        (results[m]["attention_first_trial"], label, color)
        for m, label, color in ATTENTION_METHODS
        if results.get(m, {}).get("attention_first_trial", {}).get("t_s")
    ]
    if not series:
        return None
    fig = _figure(7.0, 3.2)
    ax = fig.subplots()
    for att, label, color in series:
        ax.plot(att["t_s"], smooth(att["visual"]), color=color, lw=1.5, label=f"{label}: visual")
        ax.plot(att["t_s"], smooth(att["force"]), color=color, lw=1.5, ls="--", label=f"{label}: force")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("summed attention weight")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(
        f"{TASK_TITLES[task]}: first-layer attention, mean over heads, queries, DDIM steps (window 10)", fontsize=8
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _copy_figures(work: Path, out: Path, results: dict[str, dict[str, Any]]) -> list[str]:
    """Small, commit-ready figures in OUT/figures: the attention comparison per task, and strips and
    wrench curves of Table I's methods (every method's are in WORK/eval/<task>/<method>/)."""
    import shutil

    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for task, by_method in results.items():
        att = plot_attention_comparison(task, by_method, fig_dir / f"{task}_attention.png")
        if att is not None:
            written.append(att.name)
        for method in (m for _, m in TABLES[0].rows if m in by_method):
            src = work / "eval" / task / method
            for name, dst in (
                ("strip.png", f"{task}_{method}_strip.png"),
                ("wrench/trial_000.png", f"{task}_{method}_wrench_trial0.png"),
            ):
                if (src / name).is_file():
                    shutil.copyfile(src / name, fig_dir / dst)
                    written.append(dst)
    return written


def _merge_previous(
    out: Path, results: dict[str, dict[str, Any]], meta: dict[str, Any], only: list[str]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Cells of `only` from this run over OUT/results.json of an earlier run of the same schedule;
    the header keeps the earlier run's command and revision and lists this one's."""
    from irdp_data.errors import ConfigError

    prev_file = out / "results.json"
    if not prev_file.is_file():
        return results, meta
    prev = json.loads(prev_file.read_text())
    if prev.get("schedule_detail") != meta["schedule_detail"]:
        raise ConfigError(
            f"{prev_file}: written with another schedule ({prev.get('schedule_detail')!r}); "
            f"its cells cannot share a table with this run's ({meta['schedule_detail']!r})"
        )
    merged = {task: dict(by) for task, by in prev.get("results", {}).items()}
    for task, by in results.items():
        merged.setdefault(task, {}).update(by)
    this = {"methods": only, **{k: meta[k] for k in ("command", "git_revision", "finished_utc")}}
    runs = [r for r in prev.get("merged_runs", []) if r["methods"] != only] + [
        this
    ]  # a rerun of the same methods replaces its record
    keep = {k: prev[k] for k in ("command", "git_revision", "finished_utc", "wall_s") if k in prev}
    timings = {**prev.get("stage_wall_s_by_key", {}), **meta["stage_wall_s_by_key"]}
    return merged, {
        **meta,
        **keep,
        "merged_runs": runs,
        "stage_wall_s_by_key": timings,
        "stage_wall_s": sum(timings.values()),
    }


def _write_outputs(out: Path, results: dict[str, dict[str, Any]], meta: dict[str, Any], work: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    figures = _copy_figures(work, out, results)
    summary = {
        task: {
            m: {
                k: r[k]
                for k in (
                    "n_success",
                    "n_trials",
                    "n_failure_force",
                    "n_timeout",
                    "checkpoint_step",
                    "mean_latency_ms",
                    "p99_latency_ms",
                    "mode",
                )
                if k in r
            }
            | ({"successes_per_20": sets} if (sets := successes_per_set(r)) else {})
            for m, r in by.items()
        }
        for task, by in results.items()
    }
    (out / "results.json").write_text(json.dumps({**meta, "results": summary}, indent=1))
    head = [
        "# Reproduction of the paper's Tables I-IV in the MuJoCo tasks",
        "",
        f"- command: `{meta['command']}`",
        f"- git revision: {meta['git_revision']}",
        f"- schedule: **{meta['schedule']}** ({meta['schedule_detail']})",
        f"- finished: {meta['finished_utc']}; stage time summed over all (resumed or parallel) invocations: "
        f"{meta['stage_wall_s'] / 60:.1f} min (per stage in results.json, `stage_wall_s_by_key`)",
        "- cells: successes / trials on held-out seeds (force-limit failures / time-outs), p: two-sided Fisher "
        "exact test against ImplicitRDP's cell; '—' = not run in this schedule.",
        "",
    ]
    for run in meta.get("merged_runs", []):
        head.insert(
            -2,
            f"- cells of {', '.join(run['methods'])} from `{run['command']}` at {run['git_revision']} "
            f"(finished {run['finished_utc']}), merged into the earlier run's",
        )
    if meta["schedule"] != "full":
        head += [
            "**This is a reduced schedule** (small network, short training) so that it fits the shared 2-core",
            "CPU; its numbers are not comparable to the paper's real-robot results.",
            "",
        ]
    figures = sorted(
        set(figures) | {p.name for p in (out / "figures").glob("*.png")}
    )  # with those of a merged earlier run
    tail = ["### Figures", "", *[f"- `figures/{name}`" for name in figures], ""] if figures else []
    (out / "tables.md").write_text("\n".join(head) + render_tables(results) + "\n" + "\n".join(tail))


# --------------------------------------------------------------------------------------------
# CLI


@dataclass
class ReproduceConfig:
    """One reproduction run (the flags of `python -m pipelines.reproduce` are these fields)."""

    tasks: str = "box_flip"  # comma-separated tasks (box_flip,switch_toggle,hole_insert)
    out: str = "results"  # where tables.md and results.json go
    work: str = "runs/reproduce"  # demos, datasets, checkpoints, evaluations
    schedule: str = "reduced"  # a name of SCHEDULES: reduced (CPU) or full (GPU)
    preset: str | None = None  # irdp-train preset (none: the schedule's; 'paper' for the paper's network)
    methods: str | None = None  # comma-separated subset of the tables' methods (none: all)
    episodes: int | None = None  # demonstrations per task (none: the schedule's)
    max_steps: int | None = None  # training steps per method (none: the schedule's)
    trials: int | None = None  # evaluation trials per method (none: the schedule's)
    stages: str = "record,ingest,train,eval,tables"  # comma-separated stages to run
    jobs: int = 1  # parallel recording processes


def build_parser() -> argparse.ArgumentParser:
    from irdp_data.config import add_config_flags, add_config_options

    p = argparse.ArgumentParser(
        prog="python -m pipelines.reproduce", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_config_options(p, "ReproduceConfig's fields")
    add_config_flags(p, ReproduceConfig)
    return p


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads: no spinning threads on a shared CPU
    from dataclasses import replace
    from datetime import UTC, datetime

    from irdp_data.cli_runner import guarded
    from irdp_data.errors import ConfigError
    from pipelines.sim.tasks import TASK_NAMES

    parsed = build_parser().parse_args(argv)
    t0 = time.perf_counter()

    def body() -> int:
        from irdp_data.config import config_from_args

        args = config_from_args(ReproduceConfig, parsed)
        tasks = [t for t in args.tasks.split(",") if t]
        bad = [t for t in tasks if t not in TASK_NAMES]
        if bad or not tasks:
            raise ConfigError(f"--tasks: expected names from {', '.join(TASK_NAMES)}, got {args.tasks!r}")
        stages = set(args.stages.split(","))
        known = {"record", "ingest", "train", "eval", "tables"}
        if not stages <= known:
            raise ConfigError(f"--stages: expected a subset of {sorted(known)}, got {sorted(stages - known)}")
        only = args.methods.split(",") if args.methods else None
        all_methods = {m for t in TABLES for _, m in t.rows if m}
        if only and not set(only) <= all_methods:
            raise ConfigError(
                f"--methods: expected names from {sorted(all_methods)}, got {sorted(set(only) - all_methods)}"
            )
        if args.schedule not in SCHEDULES:
            raise ConfigError(f"--schedule: expected one of {', '.join(sorted(SCHEDULES))}, got {args.schedule!r}")
        sched = SCHEDULES[args.schedule]
        sched = replace(
            sched,
            **{
                k: v
                for k, v in (("episodes", args.episodes), ("max_steps", args.max_steps), ("trials", args.trials))
                if v is not None
            },
        )
        preset = args.preset or sched.preset
        work = Path(args.work)
        results: dict[str, dict[str, Any]] = {}
        for task in tasks:
            demos = _record(task, sched, work, args.jobs) if "record" in stages else work / "demos" / task
            data = _ingest(task, sched, work, demos) if "ingest" in stages else work / "data" / f"{task}.zarr"
            for method in methods_for(task, only):
                print(f"[{time.perf_counter() - t0:7.0f} s] {task} / {method}", flush=True)
                run = work / "runs" / task / method
                ckpt = _train(task, method, sched, work, data, preset) if "train" in stages else run / "last"
                res_file = work / "eval" / task / method / "results.json"
                if "eval" in stages and _train_done(run, sched.max_steps):  # never a checkpoint still training
                    results.setdefault(task, {})[method] = _evaluate(
                        task, method, sched, work, ckpt, data, sched.trials
                    )
                elif res_file.is_file():
                    results.setdefault(task, {})[method] = json.loads(res_file.read_text())
        if "tables" in stages:
            detail = (
                f"{sched.episodes} demos/task, preset {preset}, {sched.max_steps or 'preset'} training steps, "
                f"batch {sched.batch_size or 'preset'}, {sched.trials} trials/method"
                + "".join(f", {t} teacher errors {k} (p {p:g})" for t, p, k in sched.teacher_errors)
            )
            t_file = work / "timings.json"
            timings = json.loads(t_file.read_text()) if t_file.is_file() else {}
            meta = {
                "command": "python -m pipelines.reproduce " + " ".join(argv if argv is not None else sys.argv[1:]),
                "git_revision": _git_revision(),
                "schedule": args.schedule,
                "schedule_detail": detail,
                "finished_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
                "wall_s": time.perf_counter() - t0,
                "stage_wall_s": sum(timings.values()),
                "stage_wall_s_by_key": timings,
                "load_average_at_end": os.getloadavg()[0],
                "eval_seed_base": EVAL_SEED_BASE,
            }
            if only:
                results, meta = _merge_previous(Path(args.out), results, meta, only)
            _write_outputs(Path(args.out), results, meta, work)
            print(f"tables: {Path(args.out) / 'tables.md'}")
        return 0

    return guarded(body)


if __name__ == "__main__":
    sys.exit(main())
