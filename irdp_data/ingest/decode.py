"""Camera frames the grid uses -> RGB uint8 arrays, decoded and resized on worker threads."""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, NamedTuple

import numpy as np

__all__ = ["Compressed", "FrameDecoder", "decode_frame"]


class Compressed(NamedTuple):
    """A CompressedImage as the fast parser gives it: all that decoding needs."""

    fmt: str
    data: Any  # memoryview into the message's bytes
    t_ns: int  # header stamp, for error messages


def decode_frame(
    handle: Any, size_wh: tuple[int, int] | None, file: str, topic: str, scaled: bool = False
) -> np.ndarray:
    """One camera frame (a Compressed, a message object, or an (H, W, 3) uint8 RGB array a live
    driver hands over) -> RGB uint8, resized; run on the ingest's decoding threads and by
    `irdp_data.live`. `scaled`: JPEGs decoded at a reduced size when `size_wh` allows
    (`images.decode_compressed`, the config's jpeg_scaled_decode)."""
    from irdp_data.errors import DecodeError
    from irdp_data.images import decode_compressed, decode_image, resize_rgb
    from irdp_data.messages import has_header, stamp_ns

    if isinstance(handle, np.ndarray):
        if handle.dtype != np.uint8 or handle.ndim != 3 or handle.shape[2] != 3:
            raise DecodeError(
                f"expected an (H, W, 3) uint8 RGB image, got {handle.dtype} {handle.shape}", file=file, topic=topic
            )
        return resize_rgb(handle, size_wh) if size_wh else handle
    if isinstance(handle, Compressed):
        return decode_compressed(
            handle.fmt, handle.data, size_wh, file=file, topic=topic, t_ns=handle.t_ns, scaled=scaled
        )
    if hasattr(handle, "format"):
        t_ns = stamp_ns(handle) if has_header(handle) else None
        return decode_compressed(handle.format, handle.data, size_wh, file=file, topic=topic, t_ns=t_ns, scaled=scaled)
    rgb = decode_image(handle, file=file, topic=topic)
    return resize_rgb(rgb, size_wh) if size_wh else rgb


class FrameDecoder:
    """Decodes (and resizes) the camera frames the grid uses on worker threads, in order.

    Threads, not processes: OpenCV releases the GIL for the decode and the resize, which is
    nearly all of a frame's cost, and threads need no pickling of JPEG bytes and pixels and no
    interpreter start-up per worker. Memory is bounded: at most `max_pending` frames are in
    flight or waiting to be written.
    """

    def __init__(
        self, workers: int, size_wh: tuple[int, int] | None, file: str, topic: str, scaled: bool = False
    ) -> None:
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="irdp-decode")
        self._size = size_wh
        self._scaled = scaled
        self._file, self._topic = file, topic
        self._futures: dict[int, Future] = {}
        self.max_pending = 4 * workers + 4
        self._probe = True  # the first frame is decoded at its own size once, to tell first_wh

    first_wh: tuple[int, int] | None = None  # the recording's own frame size, from its first frame

    def submit(self, frame_id: int, handle: Any) -> None:
        fn, self._probe = (self._first_frame, False) if self._probe else (decode_frame, False)
        self._futures[frame_id] = self._pool.submit(fn, handle, self._size, self._file, self._topic, self._scaled)

    def _first_frame(
        self, handle: Any, size_wh: tuple[int, int] | None, file: str, topic: str, scaled: bool
    ) -> np.ndarray:
        """Decoded at its own size, noted, then resized like every other frame (with `scaled`, a
        JPEG's size is read from its header and the frame decoded like the others)."""
        from irdp_data.images import jpeg_size_wh, resize_rgb

        compressed = hasattr(handle, "data") and not isinstance(handle, np.ndarray)
        wh = jpeg_size_wh(handle.data) if scaled and size_wh and compressed else None
        if wh is not None:
            self.first_wh = wh
            return decode_frame(handle, size_wh, file, topic, scaled)
        rgb = decode_frame(handle, None, file, topic)
        self.first_wh = (int(rgb.shape[1]), int(rgb.shape[0]))
        return resize_rgb(rgb, size_wh) if size_wh else rgb

    @property
    def pending(self) -> int:
        return len(self._futures)

    def ready(self, frame_ids: np.ndarray) -> bool:
        return self._futures[int(frame_ids[-1])].done()  # decodes finish roughly in submission order

    def frames(self, frame_ids: np.ndarray) -> list[np.ndarray]:
        """One (1, H, W, 3) uint8 view per id, in order (waits): the rows' frames as parts for
        `EpisodeWriter.append`, not stacked (a copy of every frame, ~0.1 s a minute at 640x480).
        Frames older than the last are released."""
        images = [self._futures[int(i)].result()[None] for i in frame_ids]
        last = int(frame_ids[-1])
        for fid in [f for f in self._futures if f < last]:
            del self._futures[fid]
        return images

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
