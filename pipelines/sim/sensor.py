"""An uncompensated wrist sensor for the simulator: known bias, tool weight and mount (the truth
that `irdp-data calibrate-ft` and the ingest's correction are tested against), and the tare
routine a lab runs before recording (docs/sensor.md).

The simulator's clean wrench is the contact wrench at the TCP, in the TCP frame. A real sensor
sits `offset` away (the TCP in the sensor frame) and also reads the weight of the tool below it
and an offset:  w_s = from_tcp(w_tcp) + [R_ws^T m g, c x R_ws^T m g] + b  (irdp_data/ft_calibration.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from irdp_data.errors import ConfigError
from irdp_data.frames import invert_pose
from irdp_data.ft_calibration import FtCalibration, Mount, from_tcp, gravity_wrench, mount_from_offset, sensor_rotations

__all__ = ["SimSensor", "TareTeacher", "parse_sensor"]

TARE_RISE_M = 0.08  # the routine lifts the tool this far above its start, clear of the scene
TARE_TILTS_RAD = ((0.0, 0.0), (0.7, 0.0), (-0.7, 0.0), (0.0, 0.7), (0.0, -0.7), (0.5, 0.5))  # about TCP x, y
TARE_MOVE_STEPS = 6  # 0.6 s to reach each orientation (the sim turns at most 1.5 rad/s)
TARE_HOLD_STEPS = 12  # 1.2 s held still


@dataclass(frozen=True)
class SimSensor:
    """What the recorded wrist sensor adds to the clean TCP wrench; the frame it reports in."""

    calibration: FtCalibration
    mount: Mount
    frame: str = "ft_sensor"

    def reading(self, wrench_tcp: np.ndarray, tcp_quat_xyzw: np.ndarray) -> np.ndarray:
        """(N, 6) what the sensor reports for clean TCP wrenches (N, 6) at TCP orientations (N, 4)."""
        w = from_tcp(np.asarray(wrench_tcp, np.float64), self.mount)
        r_ws = sensor_rotations(np.asarray(tcp_quat_xyzw, np.float64), self.mount)
        cal = self.calibration
        return w + gravity_wrench(r_ws, cal.tool_mass_kg, np.asarray(cal.tool_com_m)) + np.asarray(cal.bias)

    def sensor_in_tcp(self) -> tuple[np.ndarray, np.ndarray]:
        """The sensor's pose in the TCP frame, as /tf_static publishes it (tcp -> sensor)."""
        return invert_pose(np.asarray(self.mount.tcp_pos_m), np.asarray(self.mount.tcp_quat_xyzw))

    def truth(self) -> dict[str, Any]:
        cal = self.calibration
        return {
            "bias": list(cal.bias),
            "tool_mass_kg": cal.tool_mass_kg,
            "tool_com_m": list(cal.tool_com_m),
            "sensor_offset": [*self.mount.tcp_pos_m, *self.mount.tcp_quat_xyzw],
            "frame": self.frame,
        }


def _numbers(text: str, n: tuple[int, ...], flag: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",")) if text else ()
    except ValueError:
        raise ConfigError(f"{flag}: expected comma-separated numbers, got {text!r}") from None
    if len(values) not in n:
        raise ConfigError(f"{flag}: expected {' or '.join(map(str, n))} numbers, got {text!r}")
    return values


def parse_sensor(
    bias: str, tool_mass_kg: float, com: str, offset: str, sensor_pos_in_tcp: np.ndarray
) -> SimSensor | None:
    """The flags' sensor (None when none is given: the clean TCP wrench is recorded). Without
    --sensor-offset the sensor sits where the model's sensor geom is (`sensor_pos_in_tcp`)."""
    if not (bias or tool_mass_kg or com or offset):
        return None
    cal = FtCalibration(
        bias=_numbers(bias, (6,), "--sensor-bias") if bias else (0.0,) * 6,
        tool_mass_kg=float(tool_mass_kg),
        tool_com_m=_numbers(com, (3,), "--sensor-com") if com else (0.0, 0.0, 0.0),
    )
    values = _numbers(offset, (3, 7), "--sensor-offset") if offset else tuple((-sensor_pos_in_tcp).tolist())
    return SimSensor(cal, mount_from_offset(values))


class TareTeacher:
    """The calibration routine: lift the tool clear, then hold it still at six orientations."""

    def __init__(self, start_pos_m: np.ndarray, start_quat_xyzw: np.ndarray) -> None:
        base = Rotation.from_quat(start_quat_xyzw)
        pos = np.asarray(start_pos_m, np.float64) + np.array([0.0, 0.0, TARE_RISE_M])
        self.poses = [(pos, (base * Rotation.from_euler("xy", tilt)).as_quat()) for tilt in TARE_TILTS_RAD]
        self.steps = 0
        self.finished = False

    def act(self, obs: Any) -> tuple[np.ndarray, np.ndarray]:
        per_pose = TARE_MOVE_STEPS + TARE_HOLD_STEPS
        k = min(self.steps // per_pose, len(self.poses) - 1)
        self.steps += 1
        self.finished = self.steps >= per_pose * len(self.poses)
        return self.poses[k]
