"""Log one dataset episode to a Rerun recording stream, columnar, one entity at a time.

Shows what the pipeline made of a demonstration: the camera frame of each grid step, the TCP
frame and its path in 3D, the world force as an arrow at the TCP, the virtual target (point and
line from the TCP, coloured by stiffness), the compliance ellipsoid from the 3x3 stiffness matrix,
and time series of wrench, |f| with the f_min / f_max thresholds, k_adp and the TCP-to-target
distance. Every entity is sent with one `send_columns` call (images in blocks of ~256 KiB).
Camera frames go in as JPEG (`rr.EncodedImage`, quality `jpeg_quality`, 90 by default) so the
.rrd of a long episode stays small; `jpeg_quality=0` logs the stored RGB arrays unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from irdp_data.compliance import StiffnessParams, stiffness_matrix
from irdp_data.errors import ConfigError
from viewer import entities as ent
from viewer.series import (
    AXIS_COLORS,
    blob_array,
    row_blocks,
    send_force_norm,
    send_series,
    stiffness_colors,
    time_indexes,
)

__all__ = [
    "REQUIRED_KEYS",
    "DatasetViewOptions",
    "stiffness_params_from_attrs",
    "seconds_to_ns",
    "compliance_ellipsoids",
    "log_dataset_episode",
]

REQUIRED_KEYS = ("timestamp", "tcp_pos", "tcp_quat", "wrench_tcp", "wrench_world", "stiffness", "virtual_target")


@dataclass(frozen=True)
class DatasetViewOptions:
    """How the 3D overlays are scaled; the defaults suit table-top tasks with forces of a few newtons."""

    force_scale_m_per_n: float = 0.01  # arrow length per newton of world force (5 N -> 5 cm)
    compliance_scale_m: float = 0.03  # ellipsoid semi-axis at k_min; it shrinks as k_min / k
    axis_length_m: float = 0.05  # length of the drawn TCP frame axes
    jpeg_quality: int = 90  # camera frames as JPEG of this quality (1-100); 0: the raw RGB arrays, exact

    def __post_init__(self) -> None:
        for name in ("force_scale_m_per_n", "compliance_scale_m", "axis_length_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: expected > 0, got {getattr(self, name)}")
        if not (isinstance(self.jpeg_quality, int) and 0 <= self.jpeg_quality <= 100):
            raise ConfigError(f"jpeg_quality: expected an integer 0-100 (0: raw frames), got {self.jpeg_quality!r}")


def stiffness_params_from_attrs(attrs: Mapping[str, Any]) -> StiffnessParams:
    """The parameters the ingest recorded (root attribute `stiffness_params`, else `stiffness`, else
    the stored ingest configuration's `stiffness`), or the defaults.

    Read defensively: unknown keys are ignored and missing ones keep StiffnessParams' defaults,
    so a dataset written before the parameters were recorded still opens.
    """
    candidates = [attrs.get("stiffness_params"), attrs.get("stiffness")]
    for cfg_key in ("ingest_config", "config", "ingest"):
        cfg = attrs.get(cfg_key)
        if isinstance(cfg, Mapping):
            candidates.append(cfg.get("stiffness"))
    known = {f.name for f in fields(StiffnessParams)}
    for found in candidates:
        if isinstance(found, Mapping):
            values = {k: float(v) for k, v in found.items() if k in known and isinstance(v, (int, float))}
            return StiffnessParams(**values)
    return StiffnessParams()


def seconds_to_ns(timestamp_s: np.ndarray) -> np.ndarray:
    """Stored float64 seconds since the epoch -> int64 ns (rounded: float64 holds ~0.2 us at today's epoch)."""
    return np.round(np.asarray(timestamp_s, np.float64) * 1e9).astype(np.int64)


def compliance_ellipsoids(
    force_world_n: np.ndarray, params: StiffnessParams, scale_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Semi-axes (N, 3) [m] and orientations (N, 4) xyzw of the compliance ellipsoid of each row.

    The eigenvectors of the 3x3 stiffness matrix are the ellipsoid's axes; each semi-axis is
    scale_m * k_min / k_i, so the soft direction (along the force, k_adp) is the long one.
    """
    k_matrix = stiffness_matrix(np.asarray(force_world_n, np.float64), params)
    k_eig, axes = np.linalg.eigh(k_matrix)
    axes[np.linalg.det(axes) < 0, :, 2] *= -1.0  # a proper rotation, not a reflection
    half_sizes = scale_m * params.k_min_n_per_m / np.maximum(k_eig, 1e-9)
    return half_sizes, Rotation.from_matrix(axes).as_quat()


def log_dataset_episode(
    rec: Any,
    episode: Mapping[str, np.ndarray],
    params: StiffnessParams = StiffnessParams(),
    options: DatasetViewOptions = DatasetViewOptions(),
) -> None:
    """Log every row of one episode (a `Dataset.episode(i)` dict) on the TIME and STEP timelines."""
    import rerun as rr

    t_ns = seconds_to_ns(episode["timestamp"])
    steps = np.arange(len(t_ns), dtype=np.int64)
    indexes = time_indexes(t_ns, steps)
    rec.log(ent.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if "camera0_rgb" in episode:
        _log_camera(rec, t_ns, steps, np.asarray(episode["camera0_rgb"]), options.jpeg_quality)
    pos = np.asarray(episode["tcp_pos"], np.float64)
    force_world = np.asarray(episode["wrench_world"], np.float64)[:, :3]
    stiffness = np.asarray(episode["stiffness"], np.float64)
    target = np.asarray(episode["virtual_target"], np.float64)
    colors = stiffness_colors(stiffness, params)
    _log_tcp(rec, indexes, pos, np.asarray(episode["tcp_quat"], np.float64), options)
    _log_force_arrow(rec, indexes, pos, force_world, options)
    _log_virtual_target(rec, indexes, pos, target, colors)
    _log_compliance(rec, indexes, pos, force_world, colors, params, options)
    _log_plots(rec, indexes, t_ns, steps, episode, pos, target, params)


def _log_camera(rec: Any, t_ns: np.ndarray, steps: np.ndarray, rgb: np.ndarray, jpeg_quality: int) -> None:
    import rerun as rr

    n, height, width, _ = rgb.shape
    path = f"{ent.CAMERA}/rgb"
    if jpeg_quality:
        from irdp_data.images import encode_image

        # Encoded one block at a time, so only one block of JPEG bytes is held (the raw frames are
        # the caller's array, e.g. a zarr-backed episode already in memory).
        rec.log(path, rr.EncodedImage.from_fields(media_type="image/jpeg"), static=True)
        for rows in row_blocks(n, rgb[0].nbytes // 8):  # ~8x smaller than raw at q90: similar block bytes
            blobs = [encode_image(frame, "jpeg", jpeg_quality) for frame in rgb[rows]]
            columns = rr.EncodedImage.columns(blob=blob_array(blobs))
            rec.send_columns(path, indexes=time_indexes(t_ns[rows], steps[rows]), columns=columns)
        return
    fmt = rr.components.ImageFormat(width=width, height=height, color_model="RGB", channel_datatype="U8")
    rec.log(path, rr.Image.from_fields(format=fmt), static=True)
    for rows in row_blocks(n, rgb[0].nbytes):
        columns = rr.Image.columns(buffer=blob_array(rgb[rows]))
        rec.send_columns(path, indexes=time_indexes(t_ns[rows], steps[rows]), columns=columns)


def _log_tcp(rec: Any, indexes: list[Any], pos: np.ndarray, quat_xyzw: np.ndarray, options: DatasetViewOptions) -> None:
    import rerun as rr

    rec.log(ent.TCP_PATH, rr.LineStrips3D([pos], colors=[(150, 150, 150)], radii=0.001), static=True)
    rec.log(ent.TCP, rr.TransformAxes3D(options.axis_length_m), static=True)
    rec.send_columns(ent.TCP, indexes=indexes, columns=rr.Transform3D.columns(translation=pos, quaternion=quat_xyzw))


def _log_force_arrow(
    rec: Any, indexes: list[Any], pos: np.ndarray, force_world: np.ndarray, options: DatasetViewOptions
) -> None:
    import rerun as rr

    rec.log(ent.FORCE_ARROW, rr.Arrows3D.from_fields(colors=[(230, 40, 160)], radii=0.002), static=True)
    columns = rr.Arrows3D.columns(origins=pos, vectors=force_world * options.force_scale_m_per_n)
    rec.send_columns(ent.FORCE_ARROW, indexes=indexes, columns=columns)


def _log_virtual_target(rec: Any, indexes: list[Any], pos: np.ndarray, target: np.ndarray, colors: np.ndarray) -> None:
    import rerun as rr

    rec.log(ent.VIRTUAL_TARGET, rr.Points3D.from_fields(radii=0.004), static=True)
    rec.send_columns(ent.VIRTUAL_TARGET, indexes=indexes, columns=rr.Points3D.columns(positions=target, colors=colors))
    strips = np.stack([pos, target], axis=1)  # one two-point strip per row
    rec.log(ent.TCP_TO_TARGET, rr.LineStrips3D.from_fields(radii=0.0015), static=True)
    rec.send_columns(ent.TCP_TO_TARGET, indexes=indexes, columns=rr.LineStrips3D.columns(strips=strips, colors=colors))


def _log_compliance(
    rec: Any,
    indexes: list[Any],
    pos: np.ndarray,
    force_world: np.ndarray,
    colors: np.ndarray,
    params: StiffnessParams,
    options: DatasetViewOptions,
) -> None:
    import rerun as rr

    half_sizes, quats = compliance_ellipsoids(force_world, params, options.compliance_scale_m)
    rec.log(ent.STIFFNESS_ELLIPSOID, rr.Ellipsoids3D.from_fields(fill_mode="majorwireframe"), static=True)
    columns = rr.Ellipsoids3D.columns(centers=pos, half_sizes=half_sizes, quaternions=quats, colors=colors)
    rec.send_columns(ent.STIFFNESS_ELLIPSOID, indexes=indexes, columns=columns)


def _log_plots(
    rec: Any,
    indexes: list[Any],
    t_ns: np.ndarray,
    steps: np.ndarray,
    episode: Mapping[str, np.ndarray],
    pos: np.ndarray,
    target: np.ndarray,
    params: StiffnessParams,
) -> None:
    wrench_tcp = np.asarray(episode["wrench_tcp"], np.float64)
    wrench_world = np.asarray(episode["wrench_world"], np.float64)
    for entity, values, prefix, unit in (
        (ent.FORCE_TCP, wrench_tcp[:, :3], "F", "N"),
        (ent.TORQUE_TCP, wrench_tcp[:, 3:], "T", "N m"),
        (ent.FORCE_WORLD, wrench_world[:, :3], "F", "N"),
        (ent.TORQUE_WORLD, wrench_world[:, 3:], "T", "N m"),
    ):
        send_series(rec, entity, indexes, values, [f"{prefix}{a} [{unit}]" for a in "xyz"], AXIS_COLORS)
    send_force_norm(rec, ent.FORCE_NORM, t_ns, np.linalg.norm(wrench_world[:, :3], axis=1), params, steps)
    send_series(rec, ent.STIFFNESS, indexes, episode["stiffness"], ["k_adp [N/m]"], [(120, 60, 200)])
    distance_mm = 1000.0 * np.linalg.norm(target - pos, axis=1)
    send_series(rec, ent.TCP_TO_TARGET_DISTANCE, indexes, distance_mm, ["|x_vt - x_tcp| [mm]"], [(40, 140, 140)])
