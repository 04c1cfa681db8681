"""Identify a wrist F/T sensor's bias and the tool's weight from still recordings.

  irdp-data calibrate-ft tare.mcap --out ft.yaml
  irdp-data calibrate-ft tare.bag --wrench-topic /netft_data --sensor-offset 0,0,0.087 --out ft.yaml
  irdp-data calibrate-ft one_pose.bag --tool-mass 0.45 --out ft.yaml       # bias only
  irdp-data ingest demos/ --ft-calibration ft.yaml --out lab.zarr

The recordings hold the robot still, touching nothing, in several orientations (docs/sensor.md
gives a 20-second routine). Their still stretches (irdp_data/rest_force.py) at the ingest's grid
are fitted by linear least squares (irdp_data/ft_calibration.py): bias (6 offsets), tool mass and
centre of mass in the sensor frame. The full fit needs at least 3 gravity directions 15 degrees
apart in the sensor frame; with fewer it refuses, unless --tool-mass gives the weight and only
the bias is fitted. It prints the fit's residual and condition; FT.yaml holds the calibration
(and the --sensor-offset used), which `irdp-data ingest --ft-calibration` and live observations
apply.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.errors import ConfigError

__all__ = ["HELP", "add_arguments", "run", "calibrate"]

logger = logging.getLogger(__name__)

HELP = "identify a wrist F/T sensor's bias and tool weight from still recordings -> ft.yaml"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from irdp_data.ingest.cli import add_sensor_flags

    p.add_argument("recordings", nargs="+", metavar="RECORDING", help=".mcap, ROS 2 bag directory or ROS 1 .bag")
    p.add_argument("--out", "-o", required=True, metavar="FT.yaml", help="where to write the calibration")
    p.add_argument("--wrench-topic", help="WrenchStamped topic when there are several")
    p.add_argument("--pose-topic", help="pose topic when there are several")
    p.add_argument("--pose-child-frame", help="with a /tf pose topic: the TCP's child_frame_id")
    p.add_argument("--wrench-sign", type=int, choices=(1, -1), help="as for ingest (default 1)")
    p.add_argument("--tool-mass", type=float, metavar="KG", help="known tool mass: fit the bias alone")
    p.add_argument("--tool-com", metavar="X,Y,Z", help="with --tool-mass: its centre of mass, sensor frame [m]")
    add_sensor_flags(p, calibration=False)


def _config(args: argparse.Namespace) -> Any:
    from irdp_data.ingest.cli import parse_floats
    from irdp_data.ingest_config import IngestConfig

    keys = ("wrench_topic", "pose_topic", "pose_child_frame", "wrench_sign", "tcp_frame")
    given = {k: getattr(args, k) for k in keys if getattr(args, k, None) is not None}
    if args.sensor_offset:
        given["sensor_offset"] = parse_floats(args.sensor_offset, "--sensor-offset")
    return IngestConfig(no_camera=True, **given)


def still_samples(path: str | Path, cfg: Any) -> tuple[np.ndarray, np.ndarray, Any]:
    """(signed readings (n, 6), world-from-sensor rotations (n, 3, 3), mount) at the still grid rows."""
    from irdp_data.ft_calibration import Correction, sensor_rotations
    from irdp_data.ingest.streams import select_streams
    from irdp_data.ingest.tf_chain import sensor_mount
    from irdp_data.readers import open_recording
    from irdp_data.replay import replay_recording
    from irdp_data.rest_force import still_mask

    with open_recording(path) as rec:
        mount = sensor_mount(rec, select_streams(rec, cfg), cfg)[0]
    rows = replay_recording(path, cfg, correction=Correction())  # the reading as the sensor gives it
    still = still_mask(rows["t_ns"], rows["tcp_pos"], rows["tcp_quat"])
    r_ws = sensor_rotations(rows["tcp_quat"][still].astype(np.float64), mount)
    return rows["wrench_tcp"][still].astype(np.float64), r_ws, mount


def calibrate(paths: list[str], cfg: Any, tool_mass_kg: float | None, tool_com_m: tuple[float, ...] | None) -> Any:
    """The Identification over every recording's still samples, and the mount they were taken with."""
    from irdp_data.ft_calibration import identify

    parts = [still_samples(p, cfg) for p in paths]
    mounts = {(m.tcp_pos_m, m.tcp_quat_xyzw) for _, _, m in parts}
    if len(mounts) > 1:
        raise ConfigError(
            f"{', '.join(paths)}: the recordings place the sensor differently; calibrate each mount alone"
        )
    w = np.concatenate([p[0] for p in parts])
    r = np.concatenate([p[1] for p in parts])
    if not len(w):
        raise ConfigError(f"{', '.join(paths)}: no still stretch (0.5 s under 5 mm/s and 0.05 rad/s) to calibrate from")
    return identify(w, r, tool_mass_kg=tool_mass_kg, tool_com_m=tool_com_m), parts[0][2]


def _yaml(ident: Any, mount: Any, sources: list[str]) -> str:
    import yaml

    cal = dataclasses.asdict(ident.calibration)
    fit = {
        "samples": ident.n_samples,
        "orientations": ident.n_orientations,
        "rms_force_n": round(ident.rms_force_n, 4),
        "rms_torque_nm": round(ident.rms_torque_nm, 5),
        "condition": round(ident.condition, 2),
        "bias_only": ident.bias_only,
        "recordings": sources,
    }
    data: dict[str, Any] = {"ft_calibration": {k: np.round(v, 6).tolist() for k, v in cal.items()}}
    if not mount.is_identity:
        data["sensor_offset"] = [*mount.tcp_pos_m, *mount.tcp_quat_xyzw]
    data["fit"] = fit
    head = "# irdp-data calibrate-ft: sensor bias [N, N m] and tool weight, sensor frame (docs/sensor.md)\n"
    return head + yaml.safe_dump(data, sort_keys=False)


def run(args: argparse.Namespace) -> int:
    from irdp_data.ingest.cli import parse_floats

    if args.tool_com and args.tool_mass is None:
        raise ConfigError("--tool-com: expected --tool-mass as well")
    com = parse_floats(args.tool_com, "--tool-com") if args.tool_com else None
    ident, mount = calibrate(args.recordings, _config(args), args.tool_mass, com)
    Path(args.out).write_text(_yaml(ident, mount, [str(Path(p).resolve()) for p in args.recordings]))
    cal = ident.calibration
    what = (
        "bias only (tool mass given)"
        if ident.bias_only
        else f"tool {cal.tool_mass_kg:.3f} kg at {np.round(cal.tool_com_m, 4).tolist()} m"
    )
    print(
        f"{args.out}: {what}; bias F {np.round(cal.bias[:3], 3).tolist()} N, T {np.round(cal.bias[3:], 4).tolist()} N m "
        f"from {ident.n_samples} still samples at {ident.n_orientations} orientation(s); residual "
        f"{ident.rms_force_n:.3f} N, {ident.rms_torque_nm:.4f} N m rms; condition {ident.condition:.1f}"
    )
    if ident.rms_force_n > 0.5:
        logger.warning("warning: residual %.2f N rms: was the tool touching something, or moving?", ident.rms_force_n)
    return 0
