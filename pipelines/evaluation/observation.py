"""What the policy sees: sim observations -> 10 Hz `ObsRow`s in the dataset's conventions.

The frame rendered at the recording's camera size, JPEG-compressed as the recorder does, decoded
and resized to the dataset's image size as the ingest does (`irdp_data.images.decode_compressed`,
scaled or not as the dataset's `jpeg_scaled_decode` says); the wrench at the 10 Hz instants as the
ingest samples it (optionally its causal mean), then, for a simulated wrist sensor's reading
(pipelines/evaluation/sensor.py), corrected to the TCP by the ingest's `Correction` at the
observation's orientation, in the ingest's order (sample, correct, rotate into the world).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from irdp_data.ft_calibration import Correction

__all__ = ["ObservationAdapter"]


class ObservationAdapter:
    """Sim observations -> 10 Hz `ObsRow`s in the dataset's conventions (see the module docstring)."""

    def __init__(
        self,
        wrench_key: str,
        image_size: tuple[int, int] | None,
        jpeg_quality: int,
        wrench_mean_s: float,
        scaled_decode: bool = True,
        correction: Correction | None = None,
    ) -> None:
        """`scaled_decode`: the JPEG decoded as the training dataset's ingest decoded it (its
        `jpeg_scaled_decode`; a new dataset's default: scaled); `correction`: the wrist sensor's,
        for wrench samples that are a sensor's reading (None: they are the TCP wrench)."""
        self.wrench_key, self.image_size = wrench_key, image_size
        self.jpeg_quality, self.window_ns = jpeg_quality, int(round(wrench_mean_s * 1e9))
        self.scaled_decode, self.correction = scaled_decode, correction
        self._t = np.zeros(0, np.int64)
        self._w = np.zeros((0, 6))
        self.last_wrench_tcp = np.zeros(6)  # TCP-frame wrench of the newest row (for plots)

    def reset(self) -> None:
        self._t, self._w = np.zeros(0, np.int64), np.zeros((0, 6))

    def image(self, rgb: np.ndarray) -> np.ndarray:
        from irdp_data.images import decode_compressed, encode_image, resize_rgb

        if self.jpeg_quality:  # decoded and resized by the ingest's own function
            jpeg = encode_image(rgb, "jpeg", self.jpeg_quality)
            return decode_compressed("jpeg", jpeg, self.image_size, scaled=self.scaled_decode)
        return resize_rgb(rgb, self.image_size) if self.image_size else rgb

    def wrench_tcp(self, obs: Any) -> np.ndarray:
        """The ingest's 10 Hz wrench at obs.t_ns: the sample there, or its causal mean over the window."""
        from irdp_data.sync import causal_mean

        self._t = np.concatenate([self._t, obs.wrench_t_ns])[-200:]
        self._w = np.concatenate([self._w, obs.wrench_tcp])[-200:]
        return causal_mean(self._t, self._w, np.array([obs.t_ns]), self.window_ns)[0]

    def row(self, obs: Any, use_images: bool) -> Any:
        from irdp_data.frames import wrench_tcp_to_world
        from irdp_model.inference import ObsRow

        wrench = self.wrench_tcp(obs)
        if self.correction is not None:
            wrench = self.correction.apply(wrench[None], obs.tcp_quat_xyzw[None])[0]
        self.last_wrench_tcp = wrench
        if self.wrench_key == "wrench_world":
            wrench = wrench_tcp_to_world(wrench[None], obs.tcp_quat_xyzw[None])[0]
        return ObsRow(self.image(obs.rgb) if use_images else None, obs.tcp_pos_m, obs.tcp_quat_xyzw, wrench)
