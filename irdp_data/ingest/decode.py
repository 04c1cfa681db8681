"""Camera frames the grid uses -> RGB uint8 arrays, decoded and resized on worker threads."""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, NamedTuple

import numpy as np

__all__ = ["Compressed", "FrameDecoder", "decode_frame", "usable_cores"]


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS tells it)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


class Compressed(NamedTuple):
    """A CompressedImage as the fast parser gives it: all that decoding needs."""

    fmt: str
    data: Any  # memoryview into the message's bytes
    t_ns: int  # header stamp, for error messages


def decode_frame(
    handle: Any,
    size_wh: tuple[int, int] | None,
    file: str,
    topic: str,
    scaled: bool = False,
    strict: bool = True,
) -> np.ndarray:
    """One camera frame (a Compressed, a message object, or an (H, W, 3) uint8 RGB array a live
    driver hands over) -> RGB uint8, resized; run on the ingest's decoding threads and by
    `irdp_data.live`. `scaled`: JPEGs decoded at a reduced size when `size_wh` allows
    (`images.decode_compressed`, the config's jpeg_scaled_decode). `strict`: damaged JPEG data
    is a DamagedImageError (False: libjpeg's best effort)."""
    from irdp_data.errors import DecodeError
    from irdp_data.images import decode_compressed, decode_image, resize_rgb

    if isinstance(handle, np.ndarray):
        if handle.dtype != np.uint8 or handle.ndim != 3 or handle.shape[2] != 3:
            raise DecodeError(
                f"expected an (H, W, 3) uint8 RGB image, got {handle.dtype} {handle.shape}", file=file, topic=topic
            )
        return resize_rgb(handle, size_wh) if size_wh else handle
    if isinstance(handle, Compressed) or hasattr(handle, "format"):
        fmt, t_ns = (handle.fmt, handle.t_ns) if isinstance(handle, Compressed) else (handle.format, _t_ns(handle))
        where = {"file": file, "topic": topic, "t_ns": t_ns}
        return decode_compressed(fmt, handle.data, size_wh, **where, scaled=scaled, strict=strict)
    rgb = decode_image(handle, file=file, topic=topic)
    return resize_rgb(rgb, size_wh) if size_wh else rgb


def _t_ns(msg: Any) -> int | None:
    from irdp_data.messages import has_header, stamp_ns

    return stamp_ns(msg) if has_header(msg) else None


class _Damaged(NamedTuple):
    """What a decoding thread hands back for a damaged frame under salvage."""

    error: Any  # the DamagedImageError
    handle: Any


class FrameDecoder:
    """Decodes (and resizes) the camera frames the grid uses on worker threads, in order.

    Threads, not processes: the JPEG decoder (libjpeg-turbo through simplejpeg) and OpenCV's
    resize release the GIL, which is nearly all of a frame's cost, and threads need no pickling
    of JPEG bytes and pixels and no interpreter start-up per worker. Memory is bounded: at most `max_pending` frames are in
    flight or waiting to be written. With `on_damaged` (salvage), a frame whose JPEG data is
    damaged is replaced by the last good frame before it and said through `on_damaged`;
    without, its DamagedImageError is raised when its row is written.
    """

    def __init__(
        self,
        workers: int,
        size_wh: tuple[int, int] | None,
        file: str,
        topic: str,
        scaled: bool = False,
        on_damaged: Callable[[str], None] | None = None,
    ) -> None:
        workers = max(1, min(workers, usable_cores()))  # more threads than cores only hold more frames
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="irdp-decode")
        self._size = size_wh
        self._scaled = scaled
        self._file, self._topic = file, topic
        self._futures: dict[int, Future] = {}
        self.max_pending = 4 * workers + 4
        self._probe = True  # the first frame is decoded at its own size once, to tell first_wh
        # salvage: a damaged frame is replaced by the last good one before it, said through this
        self._on_damaged = on_damaged
        self._last_good: np.ndarray | None = None
        self.damaged = 0  # frames found damaged (salvage only: otherwise the first one is raised)

    first_wh: tuple[int, int] | None = None  # the recording's own frame size, from its first frame

    def submit(self, frame_id: int, handle: Any) -> None:
        fn, self._probe = (self._first_frame, False) if self._probe else (self._decode, False)
        self._futures[frame_id] = self._pool.submit(fn, handle)

    def _decode(self, handle: Any) -> np.ndarray | _Damaged:
        from irdp_data.images import DamagedImageError

        try:
            return decode_frame(handle, self._size, self._file, self._topic, self._scaled)
        except DamagedImageError as err:
            if self._on_damaged is None:
                raise
            return _Damaged(err, handle)

    def _first_frame(self, handle: Any) -> np.ndarray | _Damaged:
        """Decoded like every other frame, its own size noted: from a compressed frame's header,
        or a raw frame decoded at its own size first."""
        from irdp_data.images import encoded_size_wh, resize_rgb

        compressed = hasattr(handle, "data") and not isinstance(handle, np.ndarray)
        wh = encoded_size_wh(handle.data) if compressed else None
        if wh is not None:
            self.first_wh = wh
            return self._decode(handle)
        rgb = decode_frame(handle, None, self._file, self._topic)
        self.first_wh = (int(rgb.shape[1]), int(rgb.shape[0]))
        return resize_rgb(rgb, self._size) if self._size else rgb

    @property
    def pending(self) -> int:
        return len(self._futures)

    def ready(self, frame_ids: np.ndarray) -> bool:
        return self._futures[int(frame_ids[-1])].done()  # decodes finish roughly in submission order

    def frames(self, frame_ids: np.ndarray) -> list[np.ndarray]:
        """One (1, H, W, 3) uint8 view per id, in order (waits): the rows' frames as parts for
        `EpisodeWriter.append`, not stacked (a copy of every frame, ~0.1 s a minute at 640x480).
        Frames older than the last are released."""
        images = []
        for i in map(int, frame_ids):
            rgb = self._futures[i].result()
            if isinstance(rgb, _Damaged):
                rgb = self._salvaged(i, rgb)
            else:
                self._last_good = rgb
            images.append(rgb[None])
        last = int(frame_ids[-1])
        for fid in [f for f in self._futures if f < last]:
            del self._futures[fid]
        return images

    def _salvaged(self, frame_id: int, bad: _Damaged) -> np.ndarray:
        """A damaged frame's stand-in: the last good frame before it, else (the recording starts
        with damage) libjpeg's best effort; said once, and kept for the id's later rows."""
        from irdp_data.readers.base import RecordingWarning

        self.damaged += 1
        if self._last_good is not None:
            rgb, instead = self._last_good, "replaced by the frame before it"
        else:
            rgb = decode_frame(bad.handle, self._size, self._file, self._topic, self._scaled, strict=False)
            instead = "kept as libjpeg recovered it (no good frame before it)"
        t = "" if bad.error.t_ns is None else f" stamped {bad.error.t_ns / 1e9:.6f}s"
        assert self._on_damaged is not None  # only salvage hands back _Damaged
        with warnings.catch_warnings():  # the ingest announces what its reader notes itself, once
            warnings.simplefilter("ignore", RecordingWarning)
            self._on_damaged(f"topic {self._topic}: camera frame{t}: {bad.error.reason}; {instead}")
        done: Future = Future()
        done.set_result(rgb)
        self._futures[frame_id] = done
        return rgb

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
