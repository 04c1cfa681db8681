"""An FT calibration file (`irdp-data calibrate-ft --out ft.yaml`), read as the IngestConfig keys it holds."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from irdp_data.errors import ConfigError

__all__ = ["read_ft_file"]


def read_ft_file(path: str | Path) -> dict[str, Any]:
    """The IngestConfig keys an FT.yaml holds: ft_calibration (and sensor_offset if it has one)."""
    from irdp_data.config import read_config_file
    from irdp_data.ft_calibration import FtCalibration

    data = read_config_file(path)
    cal = data.get("ft_calibration")
    if not isinstance(cal, dict):
        raise ConfigError(f"{path}: expected an `ft_calibration:` mapping (irdp-data calibrate-ft writes one)")
    try:
        FtCalibration(**cal)
    except TypeError as err:
        raise ConfigError(f"{path}: ft_calibration: {err}") from None
    out: dict[str, Any] = {"ft_calibration": cal}
    if data.get("sensor_offset") is not None:
        out["sensor_offset"] = tuple(data["sensor_offset"])
    return out
