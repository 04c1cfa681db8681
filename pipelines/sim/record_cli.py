"""Record scripted-teacher demonstrations, one file per episode.

    irdp-sim record --task box_flip --episodes 40 --out demos/box_flip/
    irdp-sim record --task switch_toggle --episodes 40 --format ros2 --out demos/switch/ --jobs 2

Episode i uses seed S+i (randomized scene, sensor noise, teacher variation all follow from it),
so re-running with the same --seed gives the same recordings. Each file holds a wrist camera
(JPEG, 30 Hz) with its camera info, the F/T wrench in the TCP frame (500 Hz), the TCP pose
(500 Hz), /tf (base -> flange, 500 Hz) and /tf_static (flange -> tcp, the F/T sensor and camera
frames), the commanded pose (10 Hz) and an "irdp_sim" metadata record with the task, seed, parameters and whether the
demonstration succeeded (failed ones are kept and marked). `irdp-data ingest OUT/*.mcap` reads
them with no topic flags. A summary.json beside the files lists every episode.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from irdp_data import ingest_config
from irdp_data.errors import ConfigError

__all__ = ["HELP", "add_arguments", "run", "parse_image_size"]

HELP = "record scripted demonstrations (MCAP, ROS 2 bag, ROS 1 bag)"

_WORKER_ENV = None


def parse_image_size(text: str) -> tuple[int, int]:
    """'128x96' -> (128, 96) as (width, height); the sim renders 16..1024 pixels per side."""
    return ingest_config.parse_image_size(text, min_side=16, max_side=1024)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", required=True, help="box_flip, switch_toggle or hole_insert (see `irdp-sim tasks`)")
    parser.add_argument("--episodes", type=int, default=40, help="number of episodes (default 40)")
    parser.add_argument("--out", required=True, type=Path, help="output folder (created)")
    parser.add_argument(
        "--format",
        choices=("mcap", "ros2", "ros1"),
        default="mcap",
        help="mcap: one .mcap per episode (default); ros2: a bag directory; ros1: a .bag",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode (default 0)")
    parser.add_argument("--image-size", default="128x128", help="camera WIDTHxHEIGHT (default 128x128)")
    parser.add_argument("--jobs", type=int, default=1, help="episodes recorded in parallel processes (default 1)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing episode files")
    parser.add_argument(
        "--perturb",
        type=float,
        default=0.0,
        metavar="PROB",
        help="chance (0-1) per episode that each of the task's injected errors happens: the teacher "
        "is pushed off its motion and recovers (docs/sim.md lists them and their sizes); "
        "what was injected is in summary.json (default 0: the nominal teacher)",
    )
    parser.add_argument(
        "--perturb-scale",
        type=float,
        default=1.0,
        metavar="S",
        help="multiplies the size in mm of every injected error (default 1, at most 3)",
    )
    parser.add_argument(
        "--perturb-kinds",
        default="",
        metavar="K1,K2",
        help="inject only these kinds of error, e.g. on_top,low_follow (default: all of the task's; "
        "docs/sim.md lists them)",
    )


def _record_one(
    task: str,
    seed: int,
    out: str,
    fmt: str,
    image_size: tuple[int, int],
    overwrite: bool,
    perturb: tuple[float, float, tuple[str, ...] | None] = (0.0, 1.0, None),
) -> dict:
    from dataclasses import asdict

    from pipelines.sim.env import make_env
    from pipelines.sim.record import CAMERA_RATE_HZ, episode_path, record_episode
    from pipelines.sim.tasks.perturb import PerturbConfig

    global _WORKER_ENV
    if _WORKER_ENV is None or _WORKER_ENV.task.name != task or _WORKER_ENV.image_size != image_size:
        _WORKER_ENV = make_env(task, seed=seed, image_size=image_size, camera_rate_hz=CAMERA_RATE_HZ)
    _WORKER_ENV.teacher_perturb = PerturbConfig(*perturb)
    summary = record_episode(_WORKER_ENV, seed, episode_path(out, task, seed, fmt), fmt, overwrite)  # type: ignore[arg-type]
    return {**asdict(summary), "perturbations": list(_WORKER_ENV.injected)}


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from tqdm import tqdm

    from pipelines.sim.record import episode_path
    from pipelines.sim.tasks import get_task
    from pipelines.sim.tasks.perturb import PERTURB_KINDS

    get_task(args.task)  # an unknown name fails here, before anything is written
    if args.episodes < 1:
        raise ConfigError(f"--episodes: expected >= 1, got {args.episodes}")
    if args.jobs < 1:
        raise ConfigError(f"--jobs: expected >= 1, got {args.jobs}")
    size = parse_image_size(args.image_size)
    if not 0.0 <= args.perturb <= 1.0:
        raise ConfigError(f"--perturb: expected a probability 0..1, got {args.perturb}")
    if not 0.0 < args.perturb_scale <= 3.0:
        raise ConfigError(f"--perturb-scale: expected (0, 3], got {args.perturb_scale}")
    kinds = tuple(k for k in args.perturb_kinds.split(",") if k) or None
    unknown = sorted(set(kinds or ()) - set(PERTURB_KINDS[args.task]))
    if unknown:
        raise ConfigError(
            f"--perturb-kinds: {args.task} has no {', '.join(unknown)}; "
            f"expected some of {', '.join(PERTURB_KINDS[args.task])}"
        )
    seeds = [args.seed + i for i in range(args.episodes)]
    existing = [p for s in seeds if (p := episode_path(args.out, args.task, s, args.format)).exists()]
    if existing and not args.overwrite:
        raise ConfigError(f"{existing[0]}: exists already ({len(existing)} of the episodes); pass --overwrite")
    args.out.mkdir(parents=True, exist_ok=True)
    job = (args.task, str(args.out), args.format, size, args.overwrite, (args.perturb, args.perturb_scale, kinds))
    results: list[dict] = []
    bar = tqdm(total=len(seeds), unit="episode", desc=f"record {args.task}")
    if args.jobs == 1:
        for s in seeds:
            results.append(_record_one(args.task, s, *job[1:]))
            bar.update(1)
            bar.set_postfix(success=f"{sum(r['success'] for r in results)}/{len(results)}")
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        ctx = multiprocessing.get_context("spawn")  # a fresh GL context per worker
        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx) as pool:
            futures = [pool.submit(_record_one, args.task, s, *job[1:]) for s in seeds]
            for fut in as_completed(futures):
                results.append(fut.result())
                bar.update(1)
                bar.set_postfix(success=f"{sum(r['success'] for r in results)}/{len(results)}")
    bar.close()
    results.sort(key=lambda r: r["seed"])
    (args.out / "summary.json").write_text(json.dumps(results, indent=1))
    n_ok = sum(r["success"] for r in results)
    print(
        f"{len(results)} episodes of {args.task} in {args.out}: {n_ok} succeeded "
        f"({sum(r['duration_s'] for r in results):.0f} s of demonstrations)"
    )
    return 0
