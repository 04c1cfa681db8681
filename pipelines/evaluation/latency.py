"""Robot-like latency in simulated time: when a target the policy computes may first be commanded.

On a robot that generates chunks asynchronously the slow loop (image and pose encoding, a new
chunk) runs while the arm keeps moving: a refresh started from the observation at step t is
usable SLOW ms later, and until then the fast loop keeps executing the current chunk's later rows
(the runner's `set_refresh_delay`: d = ceil(SLOW / T) steps, T the control period). Each fast
step's target is ready FAST ms after its observation. A target ready inside a control period
replaces the command from that instant on (the sim's `step(pos, quat, switch=(after_s, pos, quat))`),
so 50 ms and 100 ms differ. Pure arithmetic on times; deterministic for given compute times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from irdp_data.errors import ConfigError

__all__ = ["CONTROL_PERIOD_MS", "NO_LATENCY", "Latency", "parse_latency", "refresh_delay", "CommandTimeline"]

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


def refresh_delay(lat: Latency, period_ms: float = CONTROL_PERIOD_MS) -> tuple[int, bool]:
    """(d, early): the control steps a refresh takes (the current chunk is served meanwhile), and
    whether the new chunk is ready inside a period (SLOW not a whole number of periods)."""
    periods = lat.slow_ms / period_ms
    d = math.ceil(periods - 1e-9)
    return d, d > 0 and abs(periods - round(periods)) > 1e-9


class CommandTimeline:
    """Targets with the sim time they are ready at; per control period, the command at its start (the
    newest ready target, at first the hold pose) and at most one switch inside it (the newest target
    that becomes ready before the period ends, from its ready time on). Newest = the largest key."""

    def __init__(self, hold: Any, period_ms: float = CONTROL_PERIOD_MS) -> None:
        self.current, self.key, self.period_ms = hold, (-1, 0), period_ms  # key: (source step, early flag)
        self._pending: list[tuple[float, tuple[int, int], Any]] = []  # (ready ms, key, target)

    def push(self, key: tuple[int, int], ready_ms: float, target: Any) -> None:
        self._pending.append((ready_ms, key, target))

    def _take(self, until_ms: float) -> None:
        ready = [p for p in self._pending if p[0] <= until_ms + 1e-9 and p[1] > self.key]
        if ready:
            _, self.key, self.current = max(ready, key=lambda p: p[1])
        self._pending = [p for p in self._pending if p[1] > self.key]

    def period(self, step: int) -> tuple[Any, int, tuple[float, Any] | None]:
        """(the command at the period's start, the step it was computed from (-1: hold), and
        (seconds into the period, target) of a switch inside it or None)."""
        start_ms = step * self.period_ms
        self._take(start_ms)
        within = [p for p in self._pending if p[0] < start_ms + self.period_ms - 1e-9]
        if not within:
            return self.current, self.key[0], None
        ready_ms, _, target = max(within, key=lambda p: p[1])
        return self.current, self.key[0], ((ready_ms - start_ms) / 1000.0, target)
