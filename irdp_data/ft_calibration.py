"""Wrist force/torque sensor model: bias and tool-gravity identification, compensation, and the
transport of the wrench from the sensor to the TCP. Pure numpy, no I/O (DESIGN.md, "force sensor
model"; docs/sensor.md).

A sensor reads, in its own frame s (after the ingest's wrench sign, so a table pushing up on the
tool reads +z in world axes, and the tool's weight reads along world -z):
    F_s = F_contact + R_ws^T (m g) + b_F            g = (0, 0, -9.81) m/s^2 in the world
    T_s = T_contact + c x (R_ws^T m g) + b_T        c: the tool's centre of mass, sensor frame
Both are linear in the unknowns (m, b_F) and (m c, b_T), so one least-squares fit over still,
contact-free samples finds them. Gravity directions u = R_ws^T g / |g| seen by the sensor must
differ: the force fit needs two, the torque fit three (u x (m c) loses the part of m c along u).

The mount is the TCP pose in the sensor frame: r (the TCP origin) and R_st (the TCP's axes), as
a /tf_static sensor -> tcp transform would give. Moving the wrench to the TCP:
    F_tcp = R_st^T F_s          T_tcp = R_st^T (T_s - r x F_s)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from irdp_data.errors import ConfigError
from irdp_data.frames import rotation_matrices

__all__ = [
    "GRAVITY_M_S2",
    "MIN_ORIENTATIONS",
    "ORIENTATION_SPREAD_RAD",
    "FtCalibration",
    "Mount",
    "Identification",
    "mount_from_offset",
    "sensor_rotations",
    "gravity_wrench",
    "compensate",
    "to_tcp",
    "from_tcp",
    "count_orientations",
    "identify",
    "Correction",
]

GRAVITY_M_S2 = 9.81
MIN_ORIENTATIONS = 3  # distinct gravity directions the full fit needs (two for mass and force bias)
ORIENTATION_SPREAD_RAD = np.deg2rad(15.0)  # gravity directions closer than this count as one orientation


def _floats(name: str, value: object, n: int) -> tuple[float, ...]:
    v = np.asarray(value, np.float64).reshape(-1)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ConfigError(f"{name}: expected {n} finite numbers, got {value!r}")
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class FtCalibration:
    """What `irdp-data calibrate-ft` identifies; subtracted from the sensor's reading."""

    bias: tuple[float, ...] = (0.0,) * 6  # Fx,Fy,Fz [N], Tx,Ty,Tz [N m] offsets, sensor frame
    tool_mass_kg: float = 0.0  # the mass hanging below the sensor's measuring plate
    tool_com_m: tuple[float, ...] = (0.0, 0.0, 0.0)  # its centre of mass, sensor frame

    def __post_init__(self) -> None:
        object.__setattr__(self, "bias", _floats("ft_calibration.bias", self.bias, 6))
        object.__setattr__(self, "tool_com_m", _floats("ft_calibration.tool_com_m", self.tool_com_m, 3))
        if not (np.isfinite(self.tool_mass_kg) and 0.0 <= self.tool_mass_kg < 100.0):
            raise ConfigError(f"ft_calibration.tool_mass_kg: expected 0 <= mass < 100 kg, got {self.tool_mass_kg}")


@dataclass(frozen=True)
class Mount:
    """The TCP pose in the sensor frame; identity when the sensor reports at the TCP."""

    tcp_pos_m: tuple[float, ...] = (0.0, 0.0, 0.0)  # r: the TCP origin, sensor frame
    tcp_quat_xyzw: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0)  # R_st: the TCP's axes, sensor frame
    source: str = "none"  # where it came from: "none", "--sensor-offset", "tf ...", "EE_T_K"

    @property
    def is_identity(self) -> bool:
        return np.allclose(self.tcp_pos_m, 0.0) and abs(abs(self.tcp_quat_xyzw[3]) - 1.0) < 1e-12

    def rotation(self) -> np.ndarray:
        return rotation_matrices(np.asarray(self.tcp_quat_xyzw))[0]

    def as_dict(self) -> dict[str, object]:
        return {"tcp_pos_m": list(self.tcp_pos_m), "tcp_quat_xyzw": list(self.tcp_quat_xyzw), "source": self.source}


def mount_from_offset(values: tuple[float, ...] | list[float], source: str = "--sensor-offset") -> Mount:
    """x,y,z [m] or x,y,z,qx,qy,qz,qw: the TCP in the sensor frame."""
    v = np.asarray(values, np.float64).reshape(-1)
    if v.shape not in ((3,), (7,)) or not np.all(np.isfinite(v)):
        raise ConfigError(f"sensor_offset: expected x,y,z or x,y,z,qx,qy,qz,qw, got {list(values)!r}")
    quat = v[3:] if len(v) == 7 else np.array([0.0, 0.0, 0.0, 1.0])
    if not 0.5 < np.linalg.norm(quat) < 2.0:
        raise ConfigError(f"sensor_offset: the quaternion {quat.tolist()} is not a rotation")
    quat = quat / np.linalg.norm(quat)
    return Mount(tuple(v[:3].tolist()), tuple(quat.tolist()), source)


def sensor_rotations(tcp_quat_xyzw: np.ndarray, mount: Mount) -> np.ndarray:
    """(N, 3, 3) world-from-sensor rotations R_ws = R_wt R_st^T from the TCP's orientations."""
    r_wt = rotation_matrices(tcp_quat_xyzw)
    return r_wt @ mount.rotation().T


def gravity_wrench(r_ws: np.ndarray, tool_mass_kg: float, tool_com_m: np.ndarray) -> np.ndarray:
    """(N, 6) what the tool's weight adds to the reading at world-from-sensor rotations (N, 3, 3)."""
    g_world = np.array([0.0, 0.0, -GRAVITY_M_S2]) * tool_mass_kg
    f = np.einsum("nji,j->ni", r_ws, g_world)  # R^T (m g)
    return np.concatenate([f, np.cross(np.asarray(tool_com_m, np.float64), f)], axis=1)


def compensate(wrench_s: np.ndarray, r_ws: np.ndarray, cal: FtCalibration) -> np.ndarray:
    """(N, 6) the contact wrench in the sensor frame: the reading less bias and tool gravity."""
    w = np.asarray(wrench_s, np.float64) - np.asarray(cal.bias)
    if cal.tool_mass_kg:
        w = w - gravity_wrench(r_ws, cal.tool_mass_kg, np.asarray(cal.tool_com_m))
    return w


def to_tcp(wrench_s: np.ndarray, mount: Mount) -> np.ndarray:
    """(N, 6) sensor-frame wrench -> TCP frame, torque about the TCP point."""
    w = np.asarray(wrench_s, np.float64)
    if mount.is_identity:
        return w
    r_st = mount.rotation()
    f_s, t_s = w[:, :3], w[:, 3:]
    t_at_tcp = t_s - np.cross(np.asarray(mount.tcp_pos_m), f_s)
    return np.concatenate([f_s @ r_st, t_at_tcp @ r_st], axis=1)  # v @ R = R^T v, row by row


def from_tcp(wrench_tcp: np.ndarray, mount: Mount) -> np.ndarray:
    """Inverse of `to_tcp`: what a sensor at the mount reads for a TCP wrench (the simulator)."""
    w = np.asarray(wrench_tcp, np.float64)
    r_st = mount.rotation()
    f_s = w[:, :3] @ r_st.T
    t_s = w[:, 3:] @ r_st.T + np.cross(np.asarray(mount.tcp_pos_m), f_s)
    return np.concatenate([f_s, t_s], axis=1)


def count_orientations(r_ws: np.ndarray, spread_rad: float = ORIENTATION_SPREAD_RAD) -> int:
    """How many gravity directions in the sensor frame lie at least `spread_rad` apart (greedy)."""
    u = -r_ws[:, 2, :]  # R^T (0, 0, -1): the sensor-frame direction of gravity, one per sample
    centres: list[np.ndarray] = []
    cos_min = np.cos(spread_rad)
    for v in u:
        if all(float(v @ c) < cos_min for c in centres):
            centres.append(v)
    return len(centres)


@dataclass(frozen=True)
class Identification:
    """A calibration and how well the data determined it."""

    calibration: FtCalibration
    n_samples: int
    n_orientations: int
    rms_force_n: float  # residual of the fit over the samples
    rms_torque_nm: float
    condition: float  # of the (column-scaled) least-squares matrix: large = badly spread
    bias_only: bool  # mass and centre of mass were given, not fitted


def _lstsq(a: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Least squares with column scaling; (solution, rms residual, condition number)."""
    scale = np.linalg.norm(a, axis=0)
    scale[scale == 0] = 1.0
    x, *_ = np.linalg.lstsq(a / scale, y, rcond=None)
    s = np.linalg.svd(a / scale, compute_uv=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    x = x / scale
    rms = float(np.sqrt(np.mean((a @ x - y) ** 2) * 3))  # per sample: |residual| over 3 axes
    return x, rms, cond


def identify(
    wrench_s: np.ndarray,
    r_ws: np.ndarray,
    *,
    tool_mass_kg: float | None = None,
    tool_com_m: tuple[float, ...] | None = None,
) -> Identification:
    """Bias, tool mass and centre of mass from still, contact-free readings (N, 6) at
    world-from-sensor rotations (N, 3, 3). With `tool_mass_kg` given the mass and centre of mass
    are taken as known and only the bias is fitted (one orientation is enough then); otherwise
    at least MIN_ORIENTATIONS distinct gravity directions are needed (ConfigError if fewer)."""
    w = np.asarray(wrench_s, np.float64)
    n = len(w)
    n_orient = count_orientations(r_ws) if n else 0
    if tool_mass_kg is not None:
        known = FtCalibration(tool_mass_kg=tool_mass_kg, tool_com_m=tool_com_m or (0.0, 0.0, 0.0))
        residual = compensate(w, r_ws, known)
        bias = residual.mean(axis=0)
        spread = residual - bias
        rms_f, rms_t = (float(np.sqrt(np.mean(np.sum(spread[:, s] ** 2, axis=1)))) for s in (slice(0, 3), slice(3, 6)))
        cal = FtCalibration(tuple(bias.tolist()), known.tool_mass_kg, known.tool_com_m)
        return Identification(cal, n, n_orient, rms_f, rms_t, 1.0, True)
    if n_orient < MIN_ORIENTATIONS:
        raise ConfigError(
            f"{n_orient} orientation(s) among {n} still samples (gravity directions {np.rad2deg(ORIENTATION_SPREAD_RAD):.0f} deg "
            f"apart); the tool's mass and centre of mass need at least {MIN_ORIENTATIONS}, well spread (tilt the tool "
            "about two axes, holding each pose still for a second), or give --tool-mass KG [--tool-com X,Y,Z] to fit "
            "the bias alone"
        )
    u = np.einsum("nji,j->ni", r_ws, np.array([0.0, 0.0, -GRAVITY_M_S2]))  # R^T g, per sample
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    # force: F = m u + b_F  -> unknowns (m, b_F)
    a_f = np.concatenate([u[:, :, None], eye], axis=2).reshape(3 * n, 4)
    x_f, rms_f, cond_f = _lstsq(a_f, w[:, :3].reshape(-1))
    # torque: T = (m c) x u + b_T = -[u]x (m c) + b_T  -> unknowns (m c, b_T)
    ux = np.zeros((n, 3, 3))
    ux[:, 0, 1], ux[:, 0, 2], ux[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
    ux[:, 1, 0], ux[:, 2, 0], ux[:, 2, 1] = u[:, 2], -u[:, 1], u[:, 0]
    a_t = np.concatenate([-ux, eye], axis=2).reshape(3 * n, 6)
    x_t, rms_t, cond_t = _lstsq(a_t, w[:, 3:].reshape(-1))
    mass = max(float(x_f[0]), 0.0)
    com = x_t[:3] / mass if mass > 1e-6 else np.zeros(3)
    cal = FtCalibration(tuple(np.concatenate([x_f[1:], x_t[3:]]).tolist()), mass, tuple(com.tolist()))
    return Identification(cal, n, n_orient, rms_f, rms_t, max(cond_f, cond_t), False)


@dataclass(frozen=True)
class Correction:
    """What turns a signed sensor reading into the contact wrench at the TCP, for one recording."""

    calibration: FtCalibration | None = None
    mount: Mount = Mount()

    @property
    def active(self) -> bool:
        return self.calibration is not None or not self.mount.is_identity

    def apply(self, wrench_s: np.ndarray, tcp_quat_xyzw: np.ndarray) -> np.ndarray:
        """(N, 6) sensor reading (sign applied) at TCP orientations (N, 4) -> (N, 6) TCP wrench."""
        w = np.asarray(wrench_s, np.float64)
        if self.calibration is not None:
            w = compensate(w, sensor_rotations(tcp_quat_xyzw, self.mount), self.calibration)
        return to_tcp(w, self.mount)

    def undo(self, wrench_tcp: np.ndarray, tcp_quat_xyzw: np.ndarray) -> np.ndarray:
        """Inverse of `apply`: the sensor's reading (sign applied) behind a corrected TCP wrench."""
        w = from_tcp(np.asarray(wrench_tcp, np.float64), self.mount)
        cal = self.calibration
        if cal is not None:
            w = w + np.asarray(cal.bias)
            if cal.tool_mass_kg:
                r_ws = sensor_rotations(tcp_quat_xyzw, self.mount)
                w = w + gravity_wrench(r_ws, cal.tool_mass_kg, np.asarray(cal.tool_com_m))
        return w

    def with_bias(self, bias: np.ndarray) -> Correction:
        cal = self.calibration or FtCalibration()
        return Correction(
            FtCalibration(tuple(np.asarray(bias, float).tolist()), cal.tool_mass_kg, cal.tool_com_m), self.mount
        )

    def as_dict(self) -> dict[str, object]:
        from dataclasses import asdict

        cal = None if self.calibration is None else asdict(self.calibration)
        return {"ft_calibration": cal, "sensor_to_tcp": self.mount.as_dict()}

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> Correction:
        """From `as_dict` (an episode's provenance `wrench`); None or {}: no correction."""
        data = data or {}
        cal = data.get("ft_calibration")
        mount = data.get("sensor_to_tcp") or {}
        return cls(
            None if cal is None else FtCalibration(**cal),
            Mount(
                tuple(mount.get("tcp_pos_m", (0.0, 0.0, 0.0))),
                tuple(mount.get("tcp_quat_xyzw", (0.0, 0.0, 0.0, 1.0))),
                str(mount.get("source", "none")),
            ),
        )
