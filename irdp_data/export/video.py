"""MP4 video through PyAV: the one encoder the LeRobot export uses and the one decoder the import uses.

Frames get pts = their index in the file with time base 1/fps, so frame k sits at exactly k / fps
seconds, which is how LeRobot v3.0 finds an episode's frames (`from_timestamp` + frame time).
B-frames are off so decoding order is presentation order and the first pts is 0; a GOP of 2
(LeRobot's default `g=2`) keeps random access cheap for training loaders.
"""

from __future__ import annotations

from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.errors import DatasetError, DecodeError

__all__ = ["Mp4Writer", "read_frames", "video_info"]


class Mp4Writer:
    """Append RGB frames (H, W, 3) uint8 to one MP4 file at `fps`; `n_frames` counts them."""

    def __init__(
        self,
        path: str | Path,
        fps: int,
        width: int,
        height: int,
        codec: str = "h264",
        crf: int = 18,
        pix_fmt: str = "yuv420p",
    ) -> None:
        import av

        if pix_fmt == "yuv420p" and (width % 2 or height % 2):
            raise DatasetError(
                f"{path}: {pix_fmt} video needs even frame sizes, frames are {width}x{height}"
                " (re-ingest with an even --image-size)"
            )
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = int(fps)
        self._container = av.open(str(self.path), mode="w")
        try:
            self._stream = self._container.add_stream(codec, rate=Fraction(self.fps))
        except Exception as err:  # an encoder this FFmpeg build lacks
            self._container.close()
            raise DatasetError(f"{path}: cannot encode with {codec!r}: {' '.join(str(err).split())}") from None
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, pix_fmt
        self._stream.time_base = Fraction(1, self.fps)
        self._stream.options = {"crf": str(crf), "g": "2", "bf": "0"}
        self.codec = self._stream.codec_context.codec.canonical_name
        self.pix_fmt = pix_fmt
        self.width, self.height = width, height
        self.n_frames = 0
        self.encoded_bytes = 0

    def write(self, frames_rgb: np.ndarray) -> None:
        import av

        for rgb in frames_rgb:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            frame.pts = self.n_frames
            frame.time_base = Fraction(1, self.fps)
            packets = self._stream.encode(frame)
            self.encoded_bytes += sum(p.size for p in packets)
            self._container.mux(packets)
            self.n_frames += 1

    def size_bytes(self) -> int:
        """Bytes of video encoded so far (the file on disk lags behind the muxer's buffers)."""
        return self.encoded_bytes

    def close(self) -> None:
        if self._container is not None:
            self._container.mux(self._stream.encode(None))
            self._container.close()
            self._container = None


def read_frames(
    path: str | Path, from_s: float = 0.0, to_s: float = float("inf")
) -> Iterator[tuple[float, np.ndarray]]:
    """(time in seconds, RGB (H, W, 3) uint8) for each frame of `path` with from_s <= t < to_s
    (half a frame of slack at each end: stamps are rational, frame times floats)."""
    import av

    try:
        container = av.open(str(path))
    except Exception as err:
        raise DecodeError(f"cannot open video: {' '.join(str(err).split())}", file=path) from None
    with container:
        stream = container.streams.video[0]
        half = 0.5 / float(stream.average_rate or stream.base_rate or 1)
        if from_s > half:
            container.seek(int(max(from_s - 1.0, 0.0) / stream.time_base), stream=stream, backward=True)
        try:
            for frame in container.decode(stream):
                t = float(frame.pts * stream.time_base)
                if t < from_s - half:
                    continue
                if t >= to_s - half:
                    break
                yield t, frame.to_ndarray(format="rgb24")
        except av.error.FFmpegError as err:
            raise DecodeError(f"cannot decode video: {' '.join(str(err).split())}", file=path) from None


def video_info(writer: Mp4Writer) -> dict[str, Any]:
    """The `info` block LeRobot keeps for a video feature (what its get_video_info reads from a file)."""
    return {
        "video.height": writer.height,
        "video.width": writer.width,
        "video.codec": writer.codec,
        "video.pix_fmt": writer.pix_fmt,
        "video.is_depth_map": False,
        "video.fps": writer.fps,
        "video.channels": 3,
        "has_audio": False,
    }
