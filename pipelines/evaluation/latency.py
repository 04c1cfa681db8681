"""Robot-like latency in simulated time: when a target computed at a control step may first be commanded.

On a robot the slow loop (image and pose encoding, a new chunk) runs while the arm keeps moving,
so a chunk is usable only after its compute time, and each fast step after its own; the command
sent at a control instant is the newest target that is ready by then. The sim takes one target
per control period, so a ready time is rounded to the nearest control instant (half up): with
the runner's one-period look-ahead (latency_steps 1: the target for the next instant), a target
later than the period start by less than half a period is still in time for the instant it aims
at. Pure arithmetic on step indices; deterministic for given compute times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from irdp_data.errors import ConfigError

__all__ = ["CONTROL_PERIOD_MS", "NO_LATENCY", "Latency", "parse_latency", "ready_step", "CommandQueue"]

CONTROL_PERIOD_MS = 100.0  # pipelines.sim.env.CONTROL_PERIOD_S (kept here so --help stays light)


@dataclass(frozen=True)
class Latency:
    """Compute times of the policy's two loops."""

    slow_ms: float = 0.0  # a slow-loop refresh (encode the slow observation, draw a chunk), before its first fast step
    fast_ms: float = 0.0  # one fast step (wrench rows -> the next target)

    @property
    def zero(self) -> bool:
        return self.slow_ms == 0.0 and self.fast_ms == 0.0


NO_LATENCY = Latency()  # the policy's answer is commanded at the step it observed


def parse_latency(text: str) -> Latency | None:
    """'SLOW[,FAST]' milliseconds -> Latency; 'measured' -> None (time the policy on this machine)."""
    if text.strip() == "measured":
        return None
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(parts) not in (1, 2) or len(values) != len(parts) or not all(math.isfinite(v) and v >= 0 for v in values):
        raise ConfigError(f"--latency-ms: expected SLOW[,FAST] milliseconds >= 0 or 'measured', got {text!r}")
    return Latency(values[0], values[1] if len(values) == 2 else 0.0)


def ready_step(step: int, chunk_start: int, lat: Latency, period_ms: float = CONTROL_PERIOD_MS) -> int:
    """The first control step whose command may use the target computed from the observation at `step`:
    its fast step starts when both that observation and its chunk (started at `chunk_start`) exist."""
    start_ms = max(step * period_ms, chunk_start * period_ms + lat.slow_ms)
    return math.floor((start_ms + lat.fast_ms) / period_ms + 0.5)


class CommandQueue:
    """Targets waiting for their ready step; `command(step)` is the newest ready one (the initial pose before any)."""

    def __init__(self, hold: Any) -> None:
        self.current, self.source = hold, -1  # what is commanded, and the observation step it was computed from
        self._pending: list[tuple[int, int, Any]] = []  # (ready step, source step, target)

    def push(self, source: int, ready: int, target: Any) -> None:
        self._pending.append((ready, source, target))

    def command(self, step: int) -> tuple[Any, int]:
        ready = [p for p in self._pending if p[0] <= step]
        if ready:
            _, self.source, self.current = max(ready, key=lambda p: p[1])
            self._pending = [p for p in self._pending if p[0] > step and p[1] > self.source]
        return self.current, self.source
