"""A policy evaluated as it is deployed: the wrist sensor's reading, corrected by the live path.

With `irdp-eval --sensor-bias/--tool-mass/--sensor-com/--sensor-offset` (the flags of
`irdp-sim record`, parsed by `pipelines.sim.sensor.parse_sensor`) the sim's clean TCP wrench
samples become what that uncompensated sensor reads (`SimSensor.reading`, as the recorder writes
them). The 10 Hz sample of that reading is then corrected back to the TCP by `Correction.apply`,
built by `irdp_data.live.config_correction` from `--ft-calibration FILE` (a `calibrate-ft` file)
and the mount, exactly as `irdp-data ingest` and `LiveObservations` correct a recording:
  - the mount is the file's `sensor_offset`, else, with `--tcp-frame tcp`, the sensor's pose as the
    sim's /tf_static gives it (what the ingest finds in the sim's recordings), else none (the
    torque stays about the sensor's origin, as the ingest stores it without a TCP frame);
  - no file: no bias or tool weight is subtracted (a lab that never calibrates).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from irdp_data.errors import ConfigError
from irdp_data.ft_calibration import Correction
from pipelines.sim.sensor import SimSensor

__all__ = ["Deployment", "SensedEnv", "deployment", "deploy", "SIM_TCP_FRAME"]

SIM_TCP_FRAME = "tcp"  # the TCP's frame in the sim's TF tree (pipelines.sim.record.FRAMES)
_SENSOR_FLAGS = "--sensor-bias/--tool-mass/--sensor-com/--sensor-offset"


@dataclass(frozen=True)
class Deployment:
    """The simulated wrist sensor and the correction the deployed observation path applies to it."""

    sensor: SimSensor
    correction: Correction
    ft_file: str  # the calibration file ('' for none)
    tcp_frame: str  # '' or the TCP frame whose TF transform gave the mount

    def describe(self) -> dict[str, Any]:
        """What results.json records: the sensor's true parameters and the correction applied."""
        return {
            "sensor": self.sensor.truth(),
            "ft_calibration_file": self.ft_file or None,
            "tcp_frame": self.tcp_frame or None,
            "correction": self.correction.as_dict(),
        }


def deployment(cfg: Any, sensor_pos_in_tcp: np.ndarray) -> Deployment | None:
    """The EvalConfig's sensor and correction (None without --sensor-* flags: the clean TCP wrench);
    `sensor_pos_in_tcp`: where the model's sensor geom is (the sensor's place without --sensor-offset)."""
    from irdp_data.ft_file import read_ft_file
    from irdp_data.live import config_correction, stored_config
    from pipelines.sim.sensor import parse_sensor

    sensor = parse_sensor(cfg.sensor_bias, cfg.tool_mass, cfg.sensor_com, cfg.sensor_offset, sensor_pos_in_tcp)
    if sensor is None:
        if cfg.ft_calibration or cfg.tcp_frame:
            raise ConfigError(
                f"--ft-calibration, --tcp-frame: expected a simulated sensor to correct ({_SENSOR_FLAGS})"
            )
        return None
    if cfg.tcp_frame not in ("", SIM_TCP_FRAME):
        raise ConfigError(f"--tcp-frame: expected the sim's TCP frame {SIM_TCP_FRAME!r}, got {cfg.tcp_frame!r}")
    stored = read_ft_file(cfg.ft_calibration) if cfg.ft_calibration else {}
    if "sensor_offset" not in stored and cfg.tcp_frame:  # the sensor -> TCP transform the sim's TF publishes
        stored["sensor_offset"] = (*sensor.mount.tcp_pos_m, *sensor.mount.tcp_quat_xyzw)
    return Deployment(sensor, config_correction(stored_config(stored)), cfg.ft_calibration, cfg.tcp_frame)


def deploy(env: Any, cfg: Any, adapter: Any, wrench_mean_s: float) -> tuple[Any, Deployment | None]:
    """(the env the policy meets, its Deployment): the env behind cfg's sensor and `adapter`
    correcting its reading; the env and None without --sensor-* flags (nothing changes)."""
    from pipelines.evaluation.observation import ObservationAdapter

    dep = deployment(cfg, env.model.geom("sensor").pos)
    if dep is None:
        return env, None
    adapter.correction = dep.correction
    return SensedEnv(env, dep.sensor, ObservationAdapter("wrench_tcp", None, 0, wrench_mean_s)), dep


class SensedEnv:
    """The task's env with each observation's wrench samples replaced by the sensor's reading (at
    the TCP orientation of each sample, as the recorder writes them); everything else is the env's.
    `clean_wrench` keeps the clean 10 Hz wrench of every observation, sampled as the policy's."""

    def __init__(self, env: Any, sensor: SimSensor, sampler: Any) -> None:
        """`sampler`: an ObservationAdapter of the clean samples (its `wrench_tcp(obs)`)."""
        self.env, self.sensor, self.sampler = env, sensor, sampler
        self.clean_wrench: list[np.ndarray] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def _sensed(self, obs: Any, quat_xyzw: np.ndarray) -> Any:
        self.clean_wrench.append(self.sampler.wrench_tcp(obs))
        return replace(obs, wrench_tcp=self.sensor.reading(obs.wrench_tcp, quat_xyzw))

    def reset(self, seed: int | None = None) -> Any:
        obs = self.env.reset(seed)
        self.sampler.reset()
        self.clean_wrench = []
        return self._sensed(obs, obs.tcp_quat_xyzw[None])

    def step(self, *args: Any, **kwargs: Any) -> Any:
        res = self.env.step(*args, **kwargs)
        return replace(res, obs=self._sensed(res.obs, res.pose_quat_xyzw))

    def offset_log(self, seen_wrench: np.ndarray) -> dict[str, Any]:
        """The TCP wrench the policy saw less the clean sensor's, over a trial's rows (N, 6): the
        median vector and the largest |difference| of the force [N] and of the torque [N m]."""
        diff = np.asarray(seen_wrench) - np.stack(self.clean_wrench[: len(seen_wrench)])
        return {
            "force_offset_median_n": np.round(np.median(diff[:, :3], axis=0), 4).tolist(),
            "force_offset_max_n": round(float(np.linalg.norm(diff[:, :3], axis=1).max()), 4),
            "torque_offset_median_nm": np.round(np.median(diff[:, 3:], axis=0), 5).tolist(),
            "torque_offset_max_nm": round(float(np.linalg.norm(diff[:, 3:], axis=1).max()), 5),
        }
