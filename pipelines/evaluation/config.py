"""EvalConfig: one evaluation's task, trials and how the policy is executed (the flags of irdp-eval)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from irdp_data.errors import ConfigError
from irdp_model.inference_config import InferenceConfig
from pipelines.evaluation.latency import parse_latency

__all__ = ["EvalConfig", "DEFAULT_SEED_BASE", "RECORDER_JPEG_QUALITY", "DEFAULT_SERVER_TIMEOUT_S", "VARIANTS"]

DEFAULT_SEED_BASE = 1_000_000
RECORDER_JPEG_QUALITY = 90  # pipelines.sim.record.JPEG_QUALITY (kept here so --help stays light)
DEFAULT_SERVER_TIMEOUT_S = 5.0  # a served act slower than this counts as a dead server
VARIANTS = ("nominal", "hard")  # the sim's task variants (docs/sim.md)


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
    variant: Literal["nominal", "hard"] = (
        "nominal"  # the task variant: nominal or hard (physical variation the camera cannot see)
    )
    disturb: bool = False  # an external push on the object or the tool at a random time per seed, logged per trial
    latency_ms: str | float = field(
        default="0", metadata={"metavar": "SLOW[,FAST]|measured", "parse": str}
    )  # compute times in ms the world moves on during: slow-loop refresh, fast step ('measured': this machine's)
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
    server_timeout_s: float = DEFAULT_SERVER_TIMEOUT_S  # with --server: seconds without a reply before the run stops
    # Deployed through an uncompensated wrist sensor (irdp-sim record's flags; docs/evaluation.md); none
    # given: the policy sees the sim's clean TCP wrench.
    sensor_bias: str = field(
        default="", metadata={"metavar": "FX,..,TZ"}
    )  # the simulated sensor's offsets [N, N m], sensor frame (none of the four: the clean TCP wrench)
    tool_mass: float = field(default=0.0, metadata={"metavar": "KG"})  # mass of the tool the sensor carries [kg]
    sensor_com: str = field(default="", metadata={"metavar": "X,Y,Z"})  # the tool's centre of mass, sensor frame [m]
    sensor_offset: str = field(
        default="", metadata={"metavar": "X,Y,Z[,QX,QY,QZ,QW]"}
    )  # the TCP in the sensor frame [m] ('': where the model's sensor is)
    ft_calibration: str = field(
        default="", metadata={"metavar": "FILE"}
    )  # irdp-data calibrate-ft's file, subtracted as irdp-data ingest does ('': nothing subtracted)
    tcp_frame: str = field(
        default="", metadata={"metavar": "FRAME"}
    )  # tcp: the torque moved to the TCP by the sensor's TF transform, as ingest --tcp-frame (unless FILE has one)

    def __post_init__(self) -> None:
        if self.trials < 1:
            raise ConfigError(f"--trials: expected >= 1, got {self.trials}")
        if self.seed_base < 0:
            raise ConfigError(f"--seed-base: expected >= 0, got {self.seed_base}")
        if self.max_seconds is not None and self.max_seconds <= 0:
            raise ConfigError(f"--max-seconds: expected > 0, got {self.max_seconds}")
        if not 0 <= self.jpeg_quality <= 100:
            raise ConfigError(f"--jpeg-quality: expected 0..100, got {self.jpeg_quality}")
        if self.variant not in VARIANTS:
            raise ConfigError(f"--variant: expected one of {', '.join(VARIANTS)}, got {self.variant!r}")
        if not self.server_timeout_s > 0:
            raise ConfigError(f"--server-timeout-s: expected > 0, got {self.server_timeout_s}")
        parse_latency(str(self.latency_ms))
        from pipelines.sim.sensor import parse_sensor

        parse_sensor(self.sensor_bias, self.tool_mass, self.sensor_com, self.sensor_offset, np.zeros(3))  # malformed

    @property
    def seeds(self) -> list[int]:
        return [self.seed_base + i for i in range(self.trials)]
