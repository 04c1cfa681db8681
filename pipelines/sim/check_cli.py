"""Check that a task variant needs force: the force-feedback teacher against the same teacher blind.

    irdp-sim check-variant --task box_flip --variant hard --seeds 900000-900039
    irdp-sim check-variant --task hole_insert --seeds 1000000-1000039 --json --jobs 2 --disturb

The feedback teacher is the task's scripted teacher. The blind teacher is the same teacher planned
in the nominal world (what the camera sees, every hidden parameter at its nominal value) and
replayed without reading anything (`--plan-with middle`: planned at the hard variant's expected
hidden values instead, a stricter check). Nothing is rendered. `--json` prints
{"feedback_success_rate", "blind_success_rate", "trials", ...} with every trial (seed, success,
reason, peak force, duration, and the push with `--disturb`) under "per_trial".
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass, field
from typing import Literal

from irdp_data.config import add_config_flags, add_config_options, config_from_args
from irdp_data.errors import ConfigError

__all__ = ["HELP", "CheckConfig", "add_arguments", "run", "parse_seeds"]

HELP = "check a task variant: force-feedback teacher vs the same teacher blind (success rates)"


def parse_seeds(text: str) -> list[int]:
    """'900000-900039' (inclusive) or one seed '7' -> the list of seeds."""
    lo, sep, hi = text.partition("-")
    try:
        a, b = int(lo), int(hi) if sep else int(lo)
    except ValueError:
        raise ConfigError(f"--seeds: expected A-B (e.g. 900000-900039), got {text!r}") from None
    if a < 0 or b < a:
        raise ConfigError(f"--seeds: expected 0 <= A <= B, got {text!r}")
    return list(range(a, b + 1))


@dataclass
class CheckConfig:
    """One check (the flags of `irdp-sim check-variant` are these fields)."""

    task: str = field(default="", metadata={"required": True})  # box_flip, switch_toggle or hole_insert
    variant: Literal["nominal", "hard"] = "hard"  # nominal or hard (`irdp-sim tasks` describes them)
    seeds: str = field(default="900000-900039", metadata={"metavar": "A-B"})  # seeds A..B inclusive
    jobs: int = 0  # parallel processes (0: one per core; never more than the cores)
    disturb: bool = False  # one external push per trial on the object or the tool (docs/sim.md)
    plan_with: Literal["nominal", "middle"] = (
        "nominal"  # the blind plan's hidden values: nominal task, or the variant's mean
    )
    json: bool = False  # print the result as JSON (rates, trials, per-trial records)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_options(parser, "CheckConfig's fields")
    add_config_flags(parser, CheckConfig)


def run(args: argparse.Namespace) -> int:
    return check(config_from_args(CheckConfig, args))


def check(cfg: CheckConfig) -> int:
    """Run both teachers on every seed and print the two success rates."""
    from pipelines.sim.check import check_variant
    from pipelines.sim.disturb import DisturbanceConfig
    from pipelines.sim.tasks import get_task

    get_task(cfg.task, cfg.variant)  # unknown names fail here
    seeds = parse_seeds(cfg.seeds)
    if cfg.jobs < 0:
        raise ConfigError(f"--jobs: expected >= 0, got {cfg.jobs}")
    jobs = cfg.jobs or (os.cpu_count() or 1)
    disturb = DisturbanceConfig() if cfg.disturb else None
    result = check_variant(cfg.task, cfg.variant, seeds, jobs=jobs, disturb=disturb, plan_with=cfg.plan_with)
    if cfg.json:
        print(json.dumps(result))
        return 0
    n = result["trials"]
    fb, bl = result["feedback_success_rate"], result["blind_success_rate"]
    print(
        f"{cfg.task} ({cfg.variant}{', disturbed' if cfg.disturb else ''}), seeds {cfg.seeds}: "
        f"feedback teacher {round(fb * n)}/{n} ({100 * fb:.1f} %), "
        f"blind teacher ({cfg.plan_with} plan) {round(bl * n)}/{n} ({100 * bl:.1f} %)"
    )
    return 0
