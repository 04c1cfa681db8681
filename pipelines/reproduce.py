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
schedule's own (sample for reduced, v for the presets) is Ours' configuration, so its cell is
Ours' cell (marked in the table), not a second training of the same thing.
`--jobs N` runs N recording processes and then N cells (train and evaluate one method on one
task) at once in worker processes, DP's and RDP's long trainings first; every cell is what it
would be alone (each trains and evaluates on one thread with the reduced preset); on a 2-core
machine `--jobs 2` ran the hard Tables I-IV (23 cells) in 63 min of wall time for 123 min of
stage time. A failing cell stops the pipeline once the running cells have finished.
Heavy files (demos, datasets, checkpoints) go to --work (default runs/reproduce); OUT receives
only the tables, the per-method results and the exact command with the git revision.

`--variant hard` records, trains and evaluates on the sim's hard task variants (docs/sim.md), with
the same table specification, into OUT results/hard/ and WORK runs/reproduce_hard/ by default;
`--disturb` adds the per-seed external push to the evaluations (WORK/eval_disturb/, OUT
results/hard/disturb/ by default), and
`--latency-ms SLOW[,FAST]` evaluates with that compute time spent in simulated time (irdp-eval's
flag; WORK/eval_lat<SLOW>[_<FAST>]/ and OUT/latency_<SLOW>[_<FAST>]/ by default), e.g. the latency
sweep of one set of checkpoints: `--stages eval,tables --latency-ms 100`.
The tables' specification and the schedules are pipelines/tables.py, the Fisher test
pipelines/stats.py, the outputs pipelines/reproduce_report.py; this module runs the stages.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import logging
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from irdp_data.errors import ConfigError, StageError
from pipelines.reproduce_report import merge_previous, plot_attention_comparison, write_outputs
from pipelines.revision import git_revision
from pipelines.stats import fisher_p
from pipelines.tables import (
    OURS,
    SCHEDULES,
    TABLES,
    Schedule,
    Table,
    methods_for,
    render_tables,
    successes_per_set,
)

__all__ = [
    "TABLES",
    "SCHEDULES",
    "Schedule",
    "Table",
    "ReproduceConfig",
    "fisher_p",
    "methods_for",
    "plot_attention_comparison",
    "render_tables",
    "successes_per_set",
    "build_parser",
    "main",
]

EVAL_SEED_BASE = 1_000_000  # evaluation seeds; recordings use 0 .. episodes-1
STAGES = ("record", "ingest", "train", "eval", "tables")
log = logging.getLogger("pipelines.reproduce")  # by name: run as __main__ too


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
            finally:
                _log_as_reproduce()  # the tool set its own log prefix and levels: the next lines are the pipeline's
    gc.collect()  # the stage's datasets, models and environments go before the next stage builds its own
    _add_time(work, key, time.perf_counter() - t0)
    if rc != 0:
        raise StageError(f"{tool} failed with exit {rc} (log: {log}): {tool} {shlex.join(argv)}")


def _record(task: str, sched: Schedule, work: Path, jobs: int, variant: str) -> Path:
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
            *(["--variant", variant] if variant != "nominal" else []),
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


def _latency_slug(latency_ms: str | float) -> str:
    """'' for no latency, else e.g. 'lat100' or 'lat100_10' (a folder name)."""
    from pipelines.evaluation.latency import parse_latency

    lat = parse_latency(str(latency_ms))
    if lat is not None and lat.zero:
        return ""
    return "lat" + ("measured" if lat is None else f"{lat.slow_ms:g}" + (f"_{lat.fast_ms:g}" if lat.fast_ms else ""))


def _eval_dir(work: Path, args: ReproduceConfig) -> Path:
    """WORK/eval, with _disturb and _lat<...> for disturbed or delayed evaluations (their own cells)."""
    slug = _latency_slug(args.latency_ms)
    return work / ("eval" + ("_disturb" if args.disturb else "") + (f"_{slug}" if slug else ""))


def _same_conditions(res: dict[str, Any], args: ReproduceConfig) -> bool:
    """Whether an earlier evaluation ran in this run's variant, disturbances and latency (an
    evaluation that recorded no settings: nominal, undisturbed, no latency)."""
    prev = res.get("config", {})
    mine = (args.variant, args.disturb, _latency_slug(args.latency_ms))
    return (
        prev.get("variant", "nominal"),
        bool(prev.get("disturb")),
        _latency_slug(str(prev.get("latency_ms", "0"))),
    ) == mine


def _evaluate(task: str, method: str, args: ReproduceConfig, sched: Schedule, ckpt: Path, data: Path) -> dict[str, Any]:
    """One cell's evaluation (or its earlier results, when they are of this checkpoint, trials and variant)."""
    from pipelines.evaluation.config import EvalConfig
    from pipelines.evaluation.run import evaluate

    work = Path(args.work)
    out = _eval_dir(work, args) / task / method
    res_file = out / "results.json"
    if res_file.is_file():
        res = json.loads(res_file.read_text())
        if (
            res.get("n_trials") == sched.trials
            and res.get("checkpoint_step") == _step(ckpt)
            and _same_conditions(res, args)
        ):
            return res
    import torch

    cfg = EvalConfig(
        task=task,
        trials=sched.trials,
        seed_base=EVAL_SEED_BASE,
        method=method,
        variant=args.variant,
        disturb=args.disturb,
        latency_ms=args.latency_ms,
    )
    t0 = time.perf_counter()
    with _stage_threads():
        torch.set_num_threads(1)  # the evaluation shares the CPU with training: one thread, no oversubscription
        res = evaluate(ckpt, cfg, out, data=data, progress=True)
    _add_time(work, f"{_eval_dir(work, args).name}/{task}/{method}", time.perf_counter() - t0)
    return res


def _step(ckpt: Path) -> int:
    return int(json.loads((ckpt / "config.json").read_text()).get("step", 0))


# --------------------------------------------------------------------------------------------
# CLI


@dataclass
class ReproduceConfig:
    """One reproduction run (the flags of `python -m pipelines.reproduce` are these fields)."""

    tasks: str = "box_flip"  # comma-separated tasks (box_flip,switch_toggle,hole_insert)
    out: str | None = None  # where tables.md and results.json go (none: results, or results/hard for --variant hard)
    work: str | None = None  # demos, datasets, checkpoints, evaluations (none: runs/reproduce, or runs/reproduce_hard)
    schedule: str = "reduced"  # a name of SCHEDULES: reduced (CPU) or full (GPU)
    preset: str | None = None  # irdp-train preset (none: the schedule's; 'paper' for the paper's network)
    methods: str | None = None  # comma-separated subset of the tables' methods (none: all)
    episodes: int | None = None  # demonstrations per task (none: the schedule's)
    max_steps: int | None = None  # training steps per method (none: the schedule's)
    trials: int | None = None  # evaluation trials per method (none: the schedule's)
    stages: str = ",".join(STAGES)  # comma-separated stages to run
    jobs: int = 1  # processes: recordings at once, and cells (train + evaluate one method on one task, one thread each)
    variant: Literal["nominal", "hard"] = "nominal"  # the sim's task variant: nominal or hard (docs/sim.md)
    disturb: bool = False  # evaluate with the per-seed external push (the training demonstrations have none)
    latency_ms: str | float = field(
        default="0", metadata={"metavar": "SLOW[,FAST]|measured", "parse": str}
    )  # evaluate with this compute time spent in simulated time (irdp-eval --latency-ms)


def build_parser() -> argparse.ArgumentParser:
    from irdp_data.config import add_config_flags, add_config_options

    p = argparse.ArgumentParser(
        prog="python -m pipelines.reproduce", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_config_options(p, "ReproduceConfig's fields")
    add_config_flags(p, ReproduceConfig)
    return p


def _check_variant(variant: str) -> None:
    """An unknown variant is refused before any stage, not half-run."""
    from pipelines.evaluation.config import VARIANTS

    if variant not in VARIANTS:
        raise ConfigError(f"--variant: expected one of {', '.join(VARIANTS)}, got {variant!r}")


def _resolve(args: ReproduceConfig) -> tuple[ReproduceConfig, list[str], set[str], list[str] | None, Schedule]:
    """The checked settings: (config with out/work filled in, tasks, stages, methods or None, schedule)."""
    from pipelines.sim.tasks import TASK_NAMES

    tasks = [t for t in args.tasks.split(",") if t]
    if [t for t in tasks if t not in TASK_NAMES] or not tasks:
        raise ConfigError(f"--tasks: expected names from {', '.join(TASK_NAMES)}, got {args.tasks!r}")
    stages = set(args.stages.split(","))
    if not stages <= set(STAGES):
        raise ConfigError(f"--stages: expected a subset of {sorted(STAGES)}, got {sorted(stages - set(STAGES))}")
    only = args.methods.split(",") if args.methods else None
    all_methods = {m for t in TABLES for _, m in t.rows if m}
    if only and not set(only) <= all_methods:
        raise ConfigError(
            f"--methods: expected names from {sorted(all_methods)}, got {sorted(set(only) - all_methods)}"
        )
    if args.schedule not in SCHEDULES:
        raise ConfigError(f"--schedule: expected one of {', '.join(sorted(SCHEDULES))}, got {args.schedule!r}")
    _check_variant(args.variant)
    given = (("episodes", args.episodes), ("max_steps", args.max_steps), ("trials", args.trials))
    sched = replace(SCHEDULES[args.schedule], **{k: v for k, v in given if v is not None})
    hard, slug = args.variant != "nominal", _latency_slug(args.latency_ms)  # parsing checks the value
    out = ("results/" + args.variant if hard else "results") + ("/disturb" if args.disturb else "")
    args = replace(
        args,
        out=args.out or (out + (f"/latency_{slug[3:]}" if slug else "")),
        work=args.work or ("runs/reproduce_" + args.variant if hard else "runs/reproduce"),
    )
    return args, tasks, stages, only, sched


def _cell(
    task: str, method: str, args: ReproduceConfig, stages: set[str], sched: Schedule, data: Path, t_epoch: float
) -> dict[str, Any] | None:
    """Train (when asked) and evaluate one method on one task: its evaluation summary, None when it has none.
    Runs in this process or in a `--jobs` worker; `t_epoch` is when the pipeline started (time.time())."""
    log.info("[%7.0f s] %s / %s", time.time() - t_epoch, task, method)
    work = Path(args.work)
    run = work / "runs" / task / method
    ckpt = _train(task, method, sched, work, data, args.preset or sched.preset) if "train" in stages else run / "last"
    res_file = _eval_dir(work, args) / task / method / "results.json"
    if "eval" in stages and _train_done(run, sched.max_steps):  # never a checkpoint still training
        return _evaluate(task, method, args, sched, ckpt, data)
    return json.loads(res_file.read_text()) if res_file.is_file() else None


def _log_as_reproduce() -> None:
    """The pipeline's own log lines: its prefix and levels (at start, in each worker, after each tool)."""
    from irdp_data.cli_runner import configure_logging

    configure_logging(prefix="reproduce: ", packages=["pipelines", "irdp_model"])


# DP's U-Net and RDP's two stages train about twice as long as the transformer variants (timings.json):
# with --jobs they start first, so that no long cell is left running alone at the end
_LONG_METHODS = ("dp", "rdp")


def _run_pool(
    cells: list[tuple[str, str, Path]], args: ReproduceConfig, stages: set[str], sched: Schedule, t_epoch: float
) -> Iterator[tuple[str, str, dict[str, Any] | None]]:
    """(task, method, summary) of every cell as it finishes: in this process, or `args.jobs` at a time in
    worker processes (the reduced preset trains on one thread and the evaluation runs on one, so N jobs keep
    N cores busy; a preset with more training threads shares them)."""
    if args.jobs <= 1:
        for task, method, data in cells:
            yield task, method, _cell(task, method, args, stages, sched, data, t_epoch)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    order = sorted(cells, key=lambda c: c[1] not in _LONG_METHODS)  # stable: table order within each group
    ctx = multiprocessing.get_context("spawn")  # a fresh torch and GL context per worker
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx, initializer=_log_as_reproduce) as pool:
        futures = {pool.submit(_cell, t, m, args, stages, sched, d, t_epoch): (t, m) for t, m, d in order}
        try:
            for fut in as_completed(futures):
                yield (*futures[fut], fut.result())
        except BaseException:
            pool.shutdown(cancel_futures=True)  # the running cells finish (each resumable), no new one starts
            raise


def _same_as_ours(method: str, preset: str) -> bool:
    """Whether `method` trains exactly Ours' configuration on this preset (Table IV's row of the preset's
    own parameterisation): its cell is then Ours' cell, not trained a second time."""
    from irdp_model.config import resolve_config

    if method == OURS:
        return False
    return replace(resolve_config(preset, variant=method), variant=OURS) == resolve_config(preset, variant=OURS)


def _run_cells(
    args: ReproduceConfig, tasks: list[str], stages: set[str], only: list[str] | None, sched: Schedule, t0: float
) -> dict[str, dict[str, Any]]:
    """Every task's record / ingest and every method's train / eval stage; the evaluations' summaries."""
    work, preset = Path(args.work), args.preset or sched.preset
    cells: list[tuple[str, str]] = []
    twins: list[tuple[str, str]] = []
    data_of: dict[str, Path] = {}
    for task in tasks:
        demos = _record(task, sched, work, args.jobs, args.variant) if "record" in stages else work / "demos" / task
        data_of[task] = _ingest(task, sched, work, demos) if "ingest" in stages else work / "data" / f"{task}.zarr"
        for method in methods_for(task, only):
            (twins if _same_as_ours(method, preset) else cells).append((task, method))
    asked = set(cells)  # a twin's cell is Ours' cell: run it if not asked for
    cells += [(task, OURS) for task in dict.fromkeys(t for t, _ in twins) if (task, OURS) not in asked]
    results: dict[str, dict[str, Any]] = {}
    t_epoch = time.time() - (time.perf_counter() - t0)
    for task, method, res in _run_pool([(t, m, data_of[t]) for t, m in cells], args, stages, sched, t_epoch):
        if res is not None:
            results.setdefault(task, {})[method] = res
    for task, method in twins:
        if OURS in results.get(task, {}):
            results[task][method] = {**results[task][OURS], "same_configuration_as": OURS}
    return results


def _meta(args: ReproduceConfig, sched: Schedule, argv: list[str] | None, t0: float) -> dict[str, Any]:
    """results.json's header: the command, revision, schedule and the stages' wall times."""
    from datetime import UTC, datetime

    detail = (
        f"{sched.episodes} demos/task, preset {args.preset or sched.preset}, {sched.max_steps or 'preset'} training steps, "
        f"batch {sched.batch_size or 'preset'}, {sched.trials} trials/method"
        + "".join(f", {t} teacher errors {k} (p {p:g})" for t, p, k in sched.teacher_errors)
        + (f", task variant {args.variant}" if args.variant != "nominal" else "")
        + (", disturbed evaluations" if args.disturb else "")
        + (f", compute latency {args.latency_ms} ms" if _latency_slug(args.latency_ms) else "")
    )
    t_file = Path(args.work) / "timings.json"
    timings = json.loads(t_file.read_text()) if t_file.is_file() else {}
    return {
        "command": "python -m pipelines.reproduce " + " ".join(argv if argv is not None else sys.argv[1:]),
        "git_revision": git_revision(),
        "schedule": args.schedule,
        "schedule_detail": detail,
        "variant": args.variant,
        "disturb": args.disturb,
        "latency_ms": args.latency_ms if _latency_slug(args.latency_ms) else None,
        "finished_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "wall_s": time.perf_counter() - t0,
        "stage_wall_s": sum(timings.values()),
        "stage_wall_s_by_key": timings,
        "load_average_at_end": os.getloadavg()[0],
        "eval_seed_base": EVAL_SEED_BASE,
    }


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads: no spinning threads on a shared CPU
    from irdp_data.cli_runner import guarded

    parsed = build_parser().parse_args(argv)
    t0 = time.perf_counter()

    def body() -> int:
        from irdp_data.config import config_from_args

        args, tasks, stages, only, sched = _resolve(config_from_args(ReproduceConfig, parsed))
        _log_as_reproduce()
        results = _run_cells(args, tasks, stages, only, sched, t0)
        if "tables" in stages:
            meta = _meta(args, sched, argv, t0)
            if only:
                results, meta = merge_previous(Path(args.out), results, meta, only)
            write_outputs(Path(args.out), results, meta, Path(args.work))
            print(f"tables: {Path(args.out) / 'tables.md'}")
        return 0

    return guarded(body)


if __name__ == "__main__":
    sys.exit(main())
