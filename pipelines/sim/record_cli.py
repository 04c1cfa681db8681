"""Record scripted-teacher demonstrations, one file per episode.

    irdp-sim record --task box_flip --episodes 40 --out demos/box_flip/
    irdp-sim record --task switch_toggle --episodes 40 --format ros2 --out demos/switch/ --jobs 2
    irdp-sim record --task hole_insert --variant hard --episodes 40 --out demos/hole_hard/

Episode i uses seed S+i (randomized scene, sensor noise, teacher variation all follow from it),
so re-running with the same --seed gives the same recordings. Each file holds a wrist camera
(JPEG, 30 Hz) with its camera info, the F/T wrench in the TCP frame (500 Hz), the TCP pose
(500 Hz), /tf (base -> flange, 500 Hz) and /tf_static (flange -> tcp, the F/T sensor and camera
frames), the commanded pose (10 Hz) and an "irdp_sim" metadata record with the task, seed, parameters and whether the
demonstration succeeded (failed ones are kept and marked). `irdp-data ingest OUT/*.mcap` reads
them with no topic flags. A summary.json beside the files lists every episode.

    irdp-sim record --task hole_insert --episodes 1 --tare --tool-mass 0.35 --sensor-bias 1.5,-0.8,2.2,0.05,-0.03,0.02 --out tare/

--sensor-bias, --tool-mass, --sensor-com and --sensor-offset record an uncompensated wrist sensor
with those parameters (frame ft_sensor, its /tf_static where it is); --tare records the
calibration routine instead of the demonstration (docs/sensor.md).
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from irdp_data import ingest_config
from irdp_data.config import add_config_flags, add_config_options, config_from_args
from irdp_data.errors import ConfigError

__all__ = ["HELP", "RecordConfig", "add_arguments", "run", "record", "parse_image_size"]

HELP = "record scripted demonstrations (MCAP, ROS 2 bag, ROS 1 bag)"

_WORKER_ENV = None


def parse_image_size(text: str) -> tuple[int, int]:
    """'128x96' -> (128, 96) as (width, height); the sim renders 16..1024 pixels per side."""
    return ingest_config.parse_image_size(text, min_side=16, max_side=1024)


@dataclass
class RecordConfig:
    """One recording session (the flags of `irdp-sim record` are these fields)."""

    task: str = field(
        default="", metadata={"required": True}
    )  # box_flip, switch_toggle or hole_insert (see `irdp-sim tasks`)
    episodes: int = 40  # number of episodes
    out: str = field(default="", metadata={"required": True})  # output folder (created)
    format: Literal["mcap", "ros2", "ros1"] = "mcap"  # mcap: one .mcap per episode; ros2: a bag directory; ros1: a .bag
    seed: int = 0  # seed of the first episode
    variant: Literal["nominal", "hard"] = (
        "nominal"  # hard: hidden physical parameters drawn per seed (`irdp-sim tasks`)
    )
    image_size: str = field(default="128x128", metadata={"metavar": "WxH"})  # camera WIDTHxHEIGHT
    jobs: int = 1  # episodes recorded in parallel processes
    overwrite: bool = False  # replace existing episode files
    perturb: float = field(
        default=0.0,
        metadata={
            "metavar": "PROB",
            "help": "chance (0-1) per episode that each of the task's injected errors happens: the teacher "
            "is pushed off its motion and recovers (docs/sim.md lists them and their sizes); "
            "what was injected is in summary.json (0: the nominal teacher)",
        },
    )
    perturb_scale: float = field(
        default=1.0, metadata={"metavar": "S"}
    )  # multiplies the size in mm of every injected error (at most 3)
    perturb_kinds: str = field(
        default="", metadata={"metavar": "K1,K2"}
    )  # inject only these kinds of error, e.g. on_top,low_follow ('': all of the task's; docs/sim.md lists them)
    # An uncompensated wrist sensor with known parameters (docs/sensor.md); none given: the clean TCP wrench.
    sensor_bias: str = field(default="", metadata={"metavar": "FX,..,TZ"})  # offsets [N, N m], sensor frame
    tool_mass: float = field(default=0.0, metadata={"metavar": "KG"})  # tool weight the sensor reads
    sensor_com: str = field(default="", metadata={"metavar": "X,Y,Z"})  # the tool's centre of mass, sensor frame [m]
    sensor_offset: str = field(
        default="", metadata={"metavar": "X,Y,Z[,QX,QY,QZ,QW]"}
    )  # the TCP in the sensor frame ('': where the model's sensor is)
    tare: bool = False  # record the calibration routine (still poses in free space) instead of the demonstration


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_options(parser, "RecordConfig's fields")
    add_config_flags(parser, RecordConfig)


def _record_one(
    task: str,
    seed: int,
    out: str,
    fmt: str,
    image_size: tuple[int, int],
    overwrite: bool,
    perturb: tuple[float, float, tuple[str, ...] | None] = (0.0, 1.0, None),
    sensor: tuple[str, float, str, str, bool] = ("", 0.0, "", "", False),
    variant: str = "nominal",
) -> dict:
    from dataclasses import asdict

    from pipelines.sim.env import make_env
    from pipelines.sim.record import CAMERA_RATE_HZ, episode_path, record_episode
    from pipelines.sim.sensor import parse_sensor
    from pipelines.sim.tasks.perturb import PerturbConfig

    global _WORKER_ENV
    if _WORKER_ENV is None or (_WORKER_ENV.task.name, _WORKER_ENV.task.variant, _WORKER_ENV.image_size) != (
        task,
        variant,
        image_size,
    ):
        _WORKER_ENV = make_env(task, seed=seed, image_size=image_size, camera_rate_hz=CAMERA_RATE_HZ, variant=variant)
    _WORKER_ENV.teacher_perturb = PerturbConfig(*perturb)
    sim_sensor = parse_sensor(*sensor[:4], _WORKER_ENV.model.geom("sensor").pos)
    path = episode_path(out, task, seed, fmt)  # type: ignore[arg-type]
    summary = record_episode(_WORKER_ENV, seed, path, fmt, overwrite, sim_sensor, sensor[4])  # type: ignore[arg-type]
    return {**asdict(summary), "variant": variant, "perturbations": list(_WORKER_ENV.injected)}


def _close_worker_env() -> None:
    global _WORKER_ENV
    if _WORKER_ENV is not None:
        _WORKER_ENV.close()
        _WORKER_ENV = None


def run(args: argparse.Namespace) -> int:
    """The command line (irdp_data.cli.run_cli's contract): --config FILE -> --set -> flags, then record."""
    return record(config_from_args(RecordConfig, args))


def _checked(cfg: RecordConfig) -> tuple[tuple[int, int], tuple[str, ...] | None]:
    """Refuse bad settings before anything is written; the image size and the perturbation kinds."""
    from pipelines.sim.sensor import parse_sensor
    from pipelines.sim.tasks import get_task
    from pipelines.sim.tasks.perturb import PERTURB_KINDS

    get_task(cfg.task, cfg.variant)  # an unknown name fails here, before anything is written
    if cfg.episodes < 1:
        raise ConfigError(f"--episodes: expected >= 1, got {cfg.episodes}")
    if cfg.jobs < 1:
        raise ConfigError(f"--jobs: expected >= 1, got {cfg.jobs}")
    size = parse_image_size(cfg.image_size)
    if not 0.0 <= cfg.perturb <= 1.0:
        raise ConfigError(f"--perturb: expected a probability 0..1, got {cfg.perturb}")
    if not 0.0 < cfg.perturb_scale <= 3.0:
        raise ConfigError(f"--perturb-scale: expected (0, 3], got {cfg.perturb_scale}")
    kinds = tuple(k for k in cfg.perturb_kinds.split(",") if k) or None
    unknown = sorted(set(kinds or ()) - set(PERTURB_KINDS[cfg.task]))
    if unknown:
        raise ConfigError(
            f"--perturb-kinds: {cfg.task} has no {', '.join(unknown)}; "
            f"expected some of {', '.join(PERTURB_KINDS[cfg.task])}"
        )
    parse_sensor(cfg.sensor_bias, cfg.tool_mass, cfg.sensor_com, cfg.sensor_offset, np.zeros(3))  # malformed numbers
    return size, kinds


def record(cfg: RecordConfig) -> int:
    """Record cfg.episodes demonstrations into cfg.out (summary.json beside them)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    out = Path(cfg.out)
    from tqdm import tqdm

    from pipelines.sim.record import episode_path

    size, kinds = _checked(cfg)
    seeds = [cfg.seed + i for i in range(cfg.episodes)]
    existing = [p for s in seeds if (p := episode_path(out, cfg.task, s, cfg.format)).exists()]
    if existing and not cfg.overwrite:
        raise ConfigError(f"{existing[0]}: exists already ({len(existing)} of the episodes); pass --overwrite")
    out.mkdir(parents=True, exist_ok=True)
    sensor = (cfg.sensor_bias, cfg.tool_mass, cfg.sensor_com, cfg.sensor_offset, cfg.tare)
    job = (
        cfg.task,
        str(out),
        cfg.format,
        size,
        cfg.overwrite,
        (cfg.perturb, cfg.perturb_scale, kinds),
        sensor,
        cfg.variant,
    )
    results: list[dict] = []
    bar = tqdm(total=len(seeds), unit="episode", desc=f"record {cfg.task}")
    if cfg.jobs == 1:
        try:
            for s in seeds:
                results.append(_record_one(cfg.task, s, *job[1:]))
                bar.update(1)
                bar.set_postfix(success=f"{sum(r['success'] for r in results)}/{len(results)}")
        finally:
            _close_worker_env()  # in this process (pipelines.reproduce runs it in-process): free its renderer
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        ctx = multiprocessing.get_context("spawn")  # a fresh GL context per worker
        with ProcessPoolExecutor(max_workers=cfg.jobs, mp_context=ctx) as pool:
            futures = [pool.submit(_record_one, cfg.task, s, *job[1:]) for s in seeds]
            for fut in as_completed(futures):
                results.append(fut.result())
                bar.update(1)
                bar.set_postfix(success=f"{sum(r['success'] for r in results)}/{len(results)}")
    bar.close()
    results.sort(key=lambda r: r["seed"])
    (out / "summary.json").write_text(json.dumps(results, indent=1))
    n_ok = sum(r["success"] for r in results)
    print(
        f"{len(results)} episodes of {cfg.task} in {out}: {n_ok} succeeded "
        f"({sum(r['duration_s'] for r in results):.0f} s of demonstrations)"
    )
    return 0
