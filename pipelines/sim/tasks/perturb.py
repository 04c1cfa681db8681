"""Injected errors in the scripted teachers' motion, so that demonstrations hold recoveries.

A scripted teacher never errs, so a policy that errs is off the demonstrated states exactly when
feedback should act. In the spirit of DART (Laskey et al. 2017) a perturbed teacher is pushed off
its nominal motion while it records, and its own feedback brings it back: the recorded pose (the
action) holds the drift and the return. A `Drift` is one such excursion: an offset of the
commanded pose that grows while the teacher has not noticed it, and that the teacher takes back
once it feels it (force above `feel_n`) or sees it (`see_s` after the offset is complete).

`PerturbConfig.prob` is the chance per episode that each of a task's drift kinds is injected;
`scale` multiplies their sizes; `kinds` restricts them. Draws come from the environment's `perturb_rng`, a stream of its
own, so a perturbed recording keeps the unperturbed one's scene, sensor noise and teacher
variation. Each teacher logs what it injected in `env.injected` (the recorder's summary.json).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PERTURB_KINDS", "Drift", "Wobble", "PerturbConfig", "drift_dir"]

# The drift kinds each teacher knows (docs/sim.md describes them).
PERTURB_KINDS = {
    "box_flip": ("contact_off", "low_follow", "on_top", "overpush", "push_wobble"),
    "switch_toggle": ("misplaced", "overpress"),
    "hole_insert": ("press_on", "touch_off"),
}


@dataclass(frozen=True)
class PerturbConfig:
    prob: float = 0.0  # chance per episode and drift kind; 0: the nominal teacher
    scale: float = 1.0  # multiplies every drift's size
    kinds: tuple[str, ...] | None = None  # only these kinds (None: all of the task's)

    def wants(self, kind: str) -> bool:
        return self.kinds is None or kind in self.kinds

    def __post_init__(self) -> None:
        if not 0.0 <= self.prob <= 1.0:
            raise ValueError(f"perturb prob: expected 0..1, got {self.prob}")
        if not 0.0 < self.scale <= 3.0:
            raise ValueError(f"perturb scale: expected (0, 3], got {self.scale}")


class Drift:
    """An offset [m, world] that grows to `direction * size_m` over `grow_s`, then is taken back over `back_s`.

    States: armed (waiting for the teacher's trigger) -> growing -> back -> done. `noticed` is
    "felt" (the measured force passed `feel_n`), "seen" (`see_s` after it fully grew) or "".
    """

    def __init__(
        self,
        kind: str,
        direction: np.ndarray,
        size_m: float,
        grow_s: float,
        see_s: float,
        back_s: float,
        feel_n: float = np.inf,
    ) -> None:
        d = np.asarray(direction, float)
        self.kind, self.direction, self.size_m = kind, d / np.linalg.norm(d), float(size_m)
        self.grow_s, self.see_s, self.back_s, self.feel_n = grow_s, see_s, back_s, feel_n
        self.state, self.frac, self.peak_frac, self.t_s = "armed", 0.0, 0.0, 0.0
        self.t_start_s = self.t_notice_s = None
        self.noticed, self.peak_force_n = "", 0.0

    def trigger(self, t_s: float) -> None:
        if self.state == "armed":
            self.state, self.t_start_s = "growing", round(t_s, 3)

    @property
    def active(self) -> bool:
        return self.state in ("growing", "back")

    def notice(self, t_s: float, how: str) -> None:
        if self.state == "growing":
            self.state, self.noticed, self.t_notice_s = "back", how, round(t_s, 3)

    def settle(self, t_s: float) -> np.ndarray:
        """The teacher keeps where the drift took it: returns the offset for its plan to absorb, then ends."""
        out = self.offset()
        self.notice(t_s, "felt")
        self.state, self.frac = "done", 0.0
        return out

    def update(self, t_s: float, dt: float, force_n: float) -> np.ndarray:
        """Advance one control period; returns the offset to add to the nominal command."""
        if self.state == "growing":
            self.t_s += dt
            self.peak_force_n = max(self.peak_force_n, force_n)
            self.frac = self.peak_frac = min(self.t_s / self.grow_s, 1.0)
            if force_n > self.feel_n:
                self.notice(t_s, "felt")
            elif self.t_s >= self.grow_s + self.see_s:
                self.notice(t_s, "seen")
        elif self.state == "back":
            self.frac = max(self.frac - dt / self.back_s, 0.0)
            if self.frac == 0.0:
                self.state = "done"
        return self.offset()

    def offset(self) -> np.ndarray:
        return self.direction * (self.size_m * self.frac)

    def log(self) -> dict:
        """What was injected, for the recording's summary."""
        return {
            "kind": self.kind,
            "size_mm": round(1000 * self.size_m, 2),
            "direction": [round(float(v), 3) for v in self.direction],
            "t_start_s": self.t_start_s,
            "noticed": self.noticed,
            "t_notice_s": self.t_notice_s,
            "reached_mm": round(1000 * self.size_m * self.peak_frac, 2),
            "peak_force_n": round(self.peak_force_n, 2),
            "feel_n": None if not np.isfinite(self.feel_n) else round(self.feel_n, 2),
        }


class Wobble:
    """A continuous aiming error [m, world] along `direction`: an Ornstein-Uhlenbeck offset.

    A person's hand does not hold a pushing fingertip still: the aim wanders by millimetres, the
    force follows it, and the person's feel of the force takes it back. The offset has standard
    deviation `sigma_m` and correlation time `tau_s`; the teacher does not see it, only the force
    it causes, so the recording pairs force changes with the teacher's force-driven corrections.
    Its steps come from a generator of its own (seeded once), so the draws of other drifts do not
    depend on how long it ran.
    """

    def __init__(self, kind: str, direction: np.ndarray, sigma_m: float, tau_s: float, seed: int) -> None:
        d = np.asarray(direction, float)
        self.kind, self.direction = kind, d / np.linalg.norm(d)
        self.sigma_m, self.tau_s = float(sigma_m), float(tau_s)
        self._rng = np.random.default_rng(seed)
        self.value_m, self.peak_m, self.sum_sq, self.n = 0.0, 0.0, 0.0, 0
        self.peak_force_n, self.t_start_s = 0.0, None

    def update(self, t_s: float, dt: float, force_n: float) -> np.ndarray:
        """Advance one control period (exact OU discretisation); returns the offset to add."""
        if self.t_start_s is None:
            self.t_start_s = round(t_s, 3)
        a = np.exp(-dt / self.tau_s)
        self.value_m = a * self.value_m + self.sigma_m * np.sqrt(1.0 - a * a) * float(self._rng.normal())
        self.peak_m, self.peak_force_n = max(self.peak_m, abs(self.value_m)), max(self.peak_force_n, force_n)
        self.sum_sq, self.n = self.sum_sq + self.value_m**2, self.n + 1
        return self.direction * self.value_m

    def log(self) -> dict:
        """What was injected, for the recording's summary."""
        return {
            "kind": self.kind,
            "sigma_mm": round(1000 * self.sigma_m, 2),
            "tau_s": round(self.tau_s, 3),
            "direction": [round(float(v), 3) for v in self.direction],
            "t_start_s": self.t_start_s,
            "rms_mm": round(1000 * np.sqrt(self.sum_sq / max(self.n, 1)), 2),
            "peak_mm": round(1000 * self.peak_m, 2),
            "peak_force_n": round(self.peak_force_n, 2),
        }


def drift_dir(rng: np.random.Generator, dims: int = 2) -> np.ndarray:
    """A random unit direction in the horizontal plane (dims=2) or in space (dims=3), world axes."""
    v = rng.normal(size=dims)
    v /= np.linalg.norm(v)
    return np.array([v[0], v[1], 0.0]) if dims == 2 else v
