"""What irdp-serve enforces on every step, as pure checks: bounded inputs, bounded images, safe targets.

The rule: the server never replies ok with a non-finite or out-of-bounds target. Here is what
"bounded" means, each check raising `Refused` (an error kind and one line) for the server to
reply with:
  - observations: pose and wrench finite and within the ingest's own bounds (`MAX_FORCE_N`,
    `MAX_TORQUE_NM`, `MAX_POSITION_M` of irdp_data.ingest.feed), the quaternion's norm as the
    ingest accepts it, and the observed position inside the workspace box;
  - images: PNG or JPEG only, identified by their bytes, and the width x height their header
    declares at most `max_image_pixels`, read before anything is decoded;
  - targets: after the step and turn limits, finite and inside the workspace box (a target
    outside it is refused, never clipped: a clipped target is a pose the policy did not choose).
The workspace box defaults to the TCP position range of the checkpoint's training data (the
normaliser's statistics) widened by `workspace_margin_m` on each side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from irdp_data.errors import ConfigError
from irdp_data.images import jpeg_size_wh
from irdp_data.ingest.feed import MAX_FORCE_N, MAX_POSITION_M, MAX_TORQUE_NM

__all__ = [
    "SafetyConfig",
    "Refused",
    "check_observation",
    "check_image_header",
    "image_size_wh",
    "tcp_position_range",
    "with_checkpoint_workspace",
    "limit_target",
    "check_target",
]

_MIN_QUAT_NORM = 1e-6  # the ingest's own bound (Feeder.pose): below it a quaternion has no direction
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _off_if_zero(text: str) -> float | None:
    """A limit flag's value: 0 switches the limit off."""
    value = float(text)
    return None if value == 0 else value


@dataclass(frozen=True)
class SafetyConfig:
    """Limits the server applies to every step; None switches one off."""

    force_limit_n: float | None = field(
        default=50.0, metadata={"flag": "--force-limit", "parse": _off_if_zero}
    )  # stop the episode above this observed |F| in N (0: off)
    workspace_min_m: tuple[float, float, float] | None = None  # the box's low corner in m (None: from the checkpoint)
    workspace_max_m: tuple[float, float, float] | None = None  # the box's high corner in m
    max_step_m: float | None = field(
        default=0.05, metadata={"flag": "--max-step", "parse": _off_if_zero}
    )  # largest target distance from the observed TCP position per step in m (0: off)
    max_turn_rad: float | None = field(
        default=None, metadata={"flag": "--max-turn", "parse": _off_if_zero}
    )  # largest target rotation from the observed TCP orientation per step in rad (0: off)
    workspace_from_checkpoint: bool = True  # no box given: the training data's TCP range + margin (False: none)
    workspace_margin_m: float = field(
        default=0.1, metadata={"flag": "--workspace-margin"}
    )  # added on each side of the checkpoint's TCP position range, in m
    max_image_pixels: int = field(
        default=4096 * 4096, metadata={"flag": "--max-image-pixels"}
    )  # width x height an image's header may declare; checked before decoding

    def __post_init__(self) -> None:
        if self.force_limit_n is not None and not self.force_limit_n > 0:
            raise ConfigError(f"--force-limit: expected > 0 N, got {self.force_limit_n}")
        if self.max_step_m is not None and not self.max_step_m > 0:
            raise ConfigError(f"--max-step: expected > 0 m, got {self.max_step_m}")
        if self.max_turn_rad is not None and not 0 < self.max_turn_rad <= math.pi:
            raise ConfigError(f"--max-turn: expected 0 < angle <= pi rad, got {self.max_turn_rad}")
        if not 0 <= self.workspace_margin_m <= MAX_POSITION_M:
            raise ConfigError(
                f"--workspace-margin: expected 0 <= m <= {MAX_POSITION_M:g}, got {self.workspace_margin_m}"
            )
        if not self.max_image_pixels >= 1:
            raise ConfigError(f"--max-image-pixels: expected >= 1, got {self.max_image_pixels}")
        self._check_box()

    def _check_box(self) -> None:
        lo, hi = self.workspace_min_m, self.workspace_max_m
        if (lo is None) != (hi is None):
            raise ConfigError("--workspace: expected both corners")
        if lo is None or hi is None:
            return
        if len(lo) != 3 or len(hi) != 3 or not all(-MAX_POSITION_M <= v <= MAX_POSITION_M for v in (*lo, *hi)):
            raise ConfigError(f"--workspace: expected 3 + 3 coordinates within {MAX_POSITION_M:g} m, got {lo} .. {hi}")
        if any(a >= b for a, b in zip(lo, hi)):
            raise ConfigError(f"--workspace: expected min < max on each axis, got {lo} .. {hi}")

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The workspace box in force ((3,), (3,) in m), or None when there is none."""
        if self.workspace_min_m is None or self.workspace_max_m is None:
            return None
        return np.asarray(self.workspace_min_m, np.float64), np.asarray(self.workspace_max_m, np.float64)


class Refused(Exception):
    """A request or step the server refuses: `kind` (the reply's `error`) and a one-line message."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind, self.message = kind, message


# -- observations ----------------------------------------------------------------------------------


def _outside(pos_m: np.ndarray, box: tuple[np.ndarray, np.ndarray] | None) -> bool:
    """True unless every coordinate is within the ingest's position bound and the box (NaN: outside)."""
    inside = np.all(np.abs(pos_m) <= MAX_POSITION_M)
    if box is not None:
        inside = inside and np.all(pos_m >= box[0]) and np.all(pos_m <= box[1])
    return not bool(inside)


def check_observation(pos_m: np.ndarray, quat: np.ndarray, wrench: np.ndarray, safety: SafetyConfig) -> None:
    """Refuse ("bad_value") an observed pose or wrench the ingest would refuse, or a position outside the box."""
    # NaN fails every comparison, so each test refuses NaN, inf and absurd values alike
    if not (np.all(np.abs(wrench[:3]) <= MAX_FORCE_N) and np.all(np.abs(wrench[3:]) <= MAX_TORQUE_NM)):
        raise Refused(
            "bad_value",
            f"act: wrench {wrench.tolist()} is non-finite or beyond {MAX_FORCE_N:g} N / {MAX_TORQUE_NM:g} N m",
        )
    norm = float(np.linalg.norm(quat)) if np.all(np.isfinite(quat)) else math.nan
    if not norm > _MIN_QUAT_NORM:
        raise Refused("bad_value", f"act: quaternion {quat.tolist()} is non-finite or has no direction")
    if _outside(pos_m, safety.box):
        raise Refused("bad_value", f"act: observed position {pos_m.tolist()} m is outside {_box_text(safety)}")


def _box_text(safety: SafetyConfig) -> str:
    box = safety.box
    if box is None:
        return f"the {MAX_POSITION_M:g} m bound"
    return f"the workspace {box[0].tolist()} .. {box[1].tolist()} m"


# -- images ----------------------------------------------------------------------------------------


def image_size_wh(data: bytes) -> tuple[str, tuple[int, int] | None] | None:
    """(format, (width, height) or None) from a PNG's IHDR or a JPEG's frame header, without
    decoding; None when the bytes are neither PNG nor JPEG."""
    if data.startswith(_PNG_SIGNATURE):
        # IHDR must be the first chunk: length (4), type (4), width (4), height (4), big-endian
        if len(data) < 24 or data[12:16] != b"IHDR":
            return "png", None
        return "png", (int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big"))
    if data.startswith(b"\xff\xd8"):
        return "jpeg", jpeg_size_wh(data)
    return None


def check_image_header(fmt: Any, data: Any, max_pixels: int) -> None:
    """Refuse ("bad_image") anything but PNG/JPEG bytes of the declared `fmt` whose header
    declares at most `max_pixels`; OpenCV would otherwise decode whatever format the bytes are."""
    if not isinstance(data, bytes) or fmt not in ("png", "jpeg"):
        raise Refused("bad_image", f"act: expected an image {{fmt: png | jpeg, data: bytes}}, got fmt {fmt!r:.40}")
    found = image_size_wh(data)
    if found is None or found[0] != fmt:
        raise Refused("bad_image", f"act: image data ({len(data)} bytes) is not a {fmt.upper()} file")
    size = found[1]
    if size is None or min(size) < 1:
        raise Refused(
            "bad_image", f"act: {fmt.upper()} image ({len(data)} bytes) without a readable size in its header"
        )
    if size[0] * size[1] > max_pixels:
        raise Refused(
            "bad_image",
            f"act: {fmt.upper()} image declares {size[0]}x{size[1]} pixels, over the cap of {max_pixels} "
            "(--max-image-pixels); not decoded",
        )


# -- the workspace box -----------------------------------------------------------------------------


def tcp_position_range(normalizer: Any, window: Any) -> tuple[np.ndarray, np.ndarray]:
    """The training data's TCP position range [m] from the normaliser's proprioception statistics.

    Which proprioception dimensions hold the absolute TCP position is found by running the one
    definition of the layout (`windows.make_proprio`) on a probe pose, not restated here."""
    from irdp_model.windows import make_proprio

    probe = np.array([0.125, 0.25, 0.375])  # exact in binary, none equal to an identity rotation's entries
    h_o = window.n_obs_steps
    proprio = make_proprio(np.tile(probe, (1, h_o, 1)), np.tile([0.0, 0.0, 0.0, 1.0], (1, h_o, 1)), window)[0, -1]
    dims = [np.flatnonzero(proprio == v) for v in probe]
    if "proprio" not in normalizer.stats or any(len(d) != 1 for d in dims):
        raise ConfigError("the checkpoint's normaliser holds no TCP position range; give --workspace")
    idx = [int(d[0]) for d in dims]
    lo, hi = (np.asarray(a, np.float64).reshape(-1, a.shape[-1]) for a in normalizer.stats["proprio"])
    return lo.min(axis=0)[idx], hi.max(axis=0)[idx]


def with_checkpoint_workspace(safety: SafetyConfig, normalizer: Any, window: Any) -> SafetyConfig:
    """`safety` with its box in force: the given one, else the checkpoint's TCP range + margin, else none."""
    if safety.box is not None or not safety.workspace_from_checkpoint:
        return safety
    lo, hi = tcp_position_range(normalizer, window)
    margin = safety.workspace_margin_m
    lo, hi = np.maximum(lo - margin, -MAX_POSITION_M), np.minimum(hi + margin, MAX_POSITION_M)
    return replace(safety, workspace_min_m=tuple(lo.tolist()), workspace_max_m=tuple(hi.tolist()))


# -- targets ---------------------------------------------------------------------------------------


def _turn_limit(quat: np.ndarray, observed: np.ndarray, max_rad: float) -> np.ndarray | None:
    """The target orientation turned back towards the observed one to `max_rad`, or None if within."""
    from irdp_data.sync import slerp

    q, q0 = quat / np.linalg.norm(quat), observed / np.linalg.norm(observed)
    angle = 2.0 * math.acos(min(1.0, abs(float(np.dot(q, q0)))))
    if angle <= max_rad:
        return None
    return slerp(q0[None], q[None], np.array([max_rad / angle]))[0]


def limit_target(
    pos_m: Any, quat: Any, observed_pos_m: np.ndarray, observed_quat: np.ndarray, safety: SafetyConfig
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The target after the per-period step and turn limits, and which of them changed it.
    A non-finite target is returned as it is, for `check_target` to refuse."""
    limited = []
    pos, q = np.asarray(pos_m, np.float64), np.asarray(quat, np.float64)
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(q))):
        return pos, q, limited
    if safety.max_step_m is not None:
        step = pos - observed_pos_m
        dist = float(np.linalg.norm(step))
        if dist > safety.max_step_m:
            pos = observed_pos_m + step * (safety.max_step_m / dist)
            limited.append("max_step")
    if safety.max_turn_rad is not None and np.linalg.norm(q) > _MIN_QUAT_NORM:
        turned = _turn_limit(q, np.asarray(observed_quat, np.float64), safety.max_turn_rad)
        if turned is not None:
            q = turned
            limited.append("max_turn")
    return pos, q, limited


def check_target(pos_m: np.ndarray, quat: np.ndarray, safety: SafetyConfig) -> None:
    """Refuse a target that is non-finite ("non_finite_target") or outside the box ("unsafe_target")."""
    if not (np.all(np.isfinite(pos_m)) and np.all(np.isfinite(quat)) and np.linalg.norm(quat) > _MIN_QUAT_NORM):
        raise Refused("non_finite_target", f"the policy gave a non-finite target {pos_m.tolist()} {quat.tolist()}")
    if _outside(pos_m, safety.box):
        raise Refused("unsafe_target", f"the policy's target {pos_m.tolist()} m is outside {_box_text(safety)}")
