"""The ingest configuration: one dataclass, loadable from YAML/TOML, overridable by flags.

`irdp-data ingest --config FILE` reads it with `irdp_data.config.load_config`; the flags a user
gives override single keys (stiffness keys merge into the file's `stiffness` table). The
resolved configuration is stored in the dataset's attributes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

from irdp_data.compliance import StiffnessParams
from irdp_data.errors import ConfigError
from irdp_data.ft_calibration import FtCalibration, mount_from_offset

__all__ = [
    "IngestConfig",
    "DATA_FIELDS",
    "DEFAULT_RATE_HZ",
    "matching_flags",
    "parse_image_size",
    "stored_scaled_decode",
    "with_dataset_settings",
]


@dataclass(frozen=True)
class IngestConfig:
    """Everything `irdp-data ingest` can be told; defaults suit the simulator's recordings."""

    rate_hz: float | None = None  # grid rate of the stored dataset [Hz]; None: the dataset's, else 10
    camera_topic: str | None = None  # None: the only image topic of the recording
    wrench_topic: str | None = None  # None: the only WrenchStamped topic
    pose_topic: str | None = (
        None  # None: the only measured PoseStamped / TransformStamped (or /tf with pose_child_frame)
    )
    pose_child_frame: str | None = None  # with a tf2_msgs/TFMessage pose topic: the TCP's child_frame_id
    pose_parent_frame: str | None = None  # with /tf: the world/base frame; None: the root of the TF tree
    no_camera: bool | None = None  # force-only recordings, no camera0_rgb array; None: the dataset's, else False
    camera_offset_s: float = 0.0  # added to camera header stamps (e.g. -0.03 for frames stamped 30 ms late)
    wrench_offset_s: float = 0.0  # added to wrench header stamps
    pose_offset_s: float = 0.0  # added to pose header stamps
    image_size: tuple[int, int] | None = None  # stored (width, height); None: the dataset's, else the camera's
    # JPEGs at least twice the stored size decoded at 1/2, 1/4 or 1/8 size by libjpeg, then
    # area-resized (cheaper; pixels differ slightly from a full decode + area resize). None: as
    # the dataset was ingested; on for a new dataset (a dataset from before this key: off).
    jpeg_scaled_decode: bool | None = None
    wrench_sign: Literal[1, -1] = (
        1  # -1 for sensors reporting the force the robot applies (stored: the force on the TCP)
    )
    wrench_frame: Literal["tcp", "world"] | None = (
        None  # frame the sensor reports in; None: tcp (its own frame; FrankaState's K_F_ext_hat_K too)
    )
    # The wrist sensor (docs/sensor.md): corrected in its own frame, then moved to the TCP, before
    # the world rotation and ACP. None of them: the reading is taken as the contact wrench at the TCP.
    ft_calibration: FtCalibration | None = None  # bias, tool mass and centre of mass (irdp-data calibrate-ft)
    wrench_bias: Literal["auto"] | None = None  # auto: the bias is the mean reading over the still start
    sensor_offset: tuple[float, ...] | None = (
        None  # the TCP in the sensor frame: x,y,z [m] (,qx,qy,qz,qw); None: from TF
    )
    tcp_frame: str | None = (
        None  # the TCP's TF frame, to find the sensor -> TCP transform; None: the pose's child frame
    )
    wrench_mean_s: float = 0.0  # causal mean window over the wrench before sampling; 0: plain interpolation
    stiffness: StiffnessParams | None = None  # adaptive stiffness; None: the dataset's, else the paper's defaults
    max_gap_s: float = 0.5  # a step between consecutive stamps longer than this is refused
    reorder_window_s: float = 0.1  # stamps arriving up to this late (in stamp time) are put back in order
    decode_threads: int = 2  # image decoding threads, at most one per core (the decoders release the GIL)
    jobs: int = 1  # files ingested in parallel processes
    skip_bad: bool = False  # carry on past a bad file and report it at the end
    # Episode labels given at ingest; they override the recording's metadata (irdp_data/labels.py).
    task: str | None = None  # e.g. "box_flip"
    success: bool | None = None  # None: from the recording's metadata, else unknown
    tags: tuple[str, ...] = ()  # free tags, added to the recording's
    # Segmentation and trimming (irdp_data/ingest/segments.py); none of them: one episode per recording.
    split_on_gap_s: float | None = None  # cut where the pose stream pauses longer than this [s]
    split_topic: str | None = None  # cut at the edges of this std_msgs/Bool or sensor_msgs/Joy topic
    trim_static: bool = False  # drop the still start and end of each episode
    trim_speed_m_s: float = 0.01  # "still": TCP speed below this [m/s] ...
    trim_force_n: float = 1.0  # ... and |force| below this [N]
    keep_raw_wrench: bool = False  # also store the wrench at its recorded rate (raw/wrench_tcp, raw/wrench_t)
    salvage: bool = (
        False  # keep what can be read of a truncated / damaged recording (marked salvaged) instead of refusing it
    )

    def __post_init__(self) -> None:
        if self.rate_hz is not None and not 0.0 < self.rate_hz <= 1000.0:
            raise ConfigError(f"rate_hz: expected 0 < rate <= 1000, got {self.rate_hz}")
        if self.image_size is not None and (
            len(self.image_size) != 2 or not 0 < min(self.image_size) <= max(self.image_size) <= 4096
        ):
            raise ConfigError(f"image_size: expected (width, height) of 1..4096 pixels each, got {self.image_size}")
        if self.wrench_sign not in (1, -1):
            raise ConfigError(f"wrench_sign: expected 1 or -1, got {self.wrench_sign}")
        period_s = 1.0 / self.rate_hz if self.rate_hz is not None else float("inf")  # None: checked with the rate taken
        if self.wrench_mean_s < 0 or self.wrench_mean_s >= period_s:
            raise ConfigError(f"wrench_mean_s: expected 0 <= window < one grid period, got {self.wrench_mean_s}")
        if self.max_gap_s <= 0:
            raise ConfigError(f"max_gap_s: expected > 0, got {self.max_gap_s}")
        if not 0 <= self.reorder_window_s < self.max_gap_s:
            raise ConfigError(f"reorder_window_s: expected 0 <= window < max_gap_s, got {self.reorder_window_s}")
        if self.decode_threads < 1 or self.jobs < 1:
            raise ConfigError(f"decode_threads, jobs: expected >= 1, got {self.decode_threads}, {self.jobs}")
        if self.split_on_gap_s is not None and self.split_on_gap_s <= 0:
            raise ConfigError(f"split_on_gap_s: expected > 0, got {self.split_on_gap_s}")
        if self.split_on_gap_s is not None and self.split_topic is not None:
            raise ConfigError("split_on_gap_s, split_topic: expected one way to cut a recording, got both")
        if self.jobs > 1 and (self.split_on_gap_s is not None or self.split_topic is not None or self.trim_static):
            raise ConfigError(f"jobs: expected 1 with --split-on-gap / --split-topic / --trim-static, got {self.jobs}")
        if self.trim_speed_m_s < 0 or self.trim_force_n < 0:
            raise ConfigError(
                f"trim_speed_m_s, trim_force_n: expected >= 0, got {self.trim_speed_m_s}, {self.trim_force_n}"
            )
        if self.sensor_offset is not None:
            mount_from_offset(self.sensor_offset)  # refuses a malformed offset here, once
        if self.no_camera and self.camera_topic:
            raise ConfigError(f"no_camera: expected no camera_topic with no_camera, got {self.camera_topic!r}")


DEFAULT_RATE_HZ = 10.0  # a new dataset's grid rate

# Keys that change what is stored: every episode of a dataset must agree on them.
DATA_FIELDS = ("rate_hz", "no_camera", "image_size", "stiffness", "jpeg_scaled_decode")


def stored_scaled_decode(stored: Mapping[str, Any] | None) -> bool:
    """The JPEG decoding a dataset's stored ingest configuration says: a new dataset (None) gets
    the scaled decoding, a dataset from before the key was decoded in full."""
    return True if stored is None else bool(stored.get("jpeg_scaled_decode", False))


def with_dataset_settings(cfg: IngestConfig, stored: Mapping[str, Any] | None) -> IngestConfig:
    """`cfg` with what the user left unset (None) taken from the dataset (`stored`: its ingest
    configuration, None for a new dataset): the grid rate, whether there is a camera (a camera
    topic given says there is), the JPEG decoding (`stored_scaled_decode`), the stored image
    size, the stiffness parameters (a new dataset's: the paper's defaults)."""
    from irdp_data.config import load_config

    changes: dict[str, Any] = {}
    if cfg.rate_hz is None:
        changes["rate_hz"] = float((stored or {}).get("rate_hz", DEFAULT_RATE_HZ))
    if cfg.no_camera is None:
        changes["no_camera"] = cfg.camera_topic is None and bool((stored or {}).get("no_camera", False))
    if cfg.jpeg_scaled_decode is None:
        changes["jpeg_scaled_decode"] = stored_scaled_decode(stored)
    if cfg.image_size is None and stored is not None and stored.get("image_size"):
        changes["image_size"] = tuple(stored["image_size"])
    if cfg.stiffness is None:
        given = stored.get("stiffness") if stored is not None else None
        changes["stiffness"] = (
            load_config(StiffnessParams, None, given) if isinstance(given, dict) else StiffnessParams()
        )
    return dataclasses.replace(cfg, **changes) if changes else cfg


# The ingest's flag for each key of DATA_FIELDS (stiffness: for each of its keys).
_FLAGS = {
    "rate_hz": "--rate",
    "no_camera": "--no-camera",
    "image_size": "--image-size",
    "f_min_n": "--f-min",
    "f_max_n": "--f-max",
    "k_min_n_per_m": "--k-min",
    "k_max_n_per_m": "--k-max",
    "k_high_n_per_m": "--k-high",
}


def matching_flags(key: str, stored: Any, given: Any) -> str:
    """The flags that would make `given` (a DATA_FIELDS value, as config_to_dict writes it) match
    the dataset's `stored` one, for a refusal's message."""
    if key == "stiffness" and isinstance(stored, dict) and isinstance(given, dict):
        return " ".join(f"{_FLAGS.get(k, k)} {v:g}" for k, v in stored.items() if given.get(k) != v)
    if key == "image_size" and stored:
        return f"--image-size {stored[0]}x{stored[1]}"
    if key == "jpeg_scaled_decode":
        return "--jpeg-scaled-decode" if stored else "--no-jpeg-scaled-decode"
    if key == "no_camera":
        return "--no-camera" if stored else "no --no-camera"
    if key == "image_size":
        return "no --image-size"
    return f"{_FLAGS.get(key, key)} {stored:g}" if isinstance(stored, (int, float)) else f"{key}={stored}"


def parse_image_size(text: str, min_side: int = 1, max_side: int | None = None) -> tuple[int, int]:
    """'320x240' -> (320, 240) as (width, height); every tool's --image-size goes through here."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--image-size: expected WIDTHxHEIGHT such as 320x240, got {text!r}") from None
    if min(w, h) < min_side or (max_side is not None and max(w, h) > max_side):
        bound = f"{min_side}..{max_side}" if max_side is not None else f"at least {min_side}"
        raise ConfigError(f"--image-size: expected {bound} pixels per side, got {text!r}")
    return w, h
