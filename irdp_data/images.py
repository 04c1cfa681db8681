"""Camera messages to RGB pixels, and the one resize the project uses.

The ingest and the closed-loop evaluation both go through `decode_image` / `resize_rgb`, so the
policy sees the same pixels in training and in simulation. Pure apart from OpenCV.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from irdp_data.errors import DecodeError

__all__ = [
    "decode_compressed",
    "decode_image",
    "decode_jpeg_or_png",
    "encode_image",
    "jpeg_size_wh",
    "jpeg_scale",
    "resize_rgb",
    "RAW_ENCODINGS",
]

# Raw sensor_msgs/Image encodings we read: channels and the channel order relative to RGB.
RAW_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "rgb8": (3, None),
    "bgr8": (3, cv2.COLOR_BGR2RGB),
    "rgba8": (4, cv2.COLOR_RGBA2RGB),
    "bgra8": (4, cv2.COLOR_BGRA2RGB),
    "mono8": (1, cv2.COLOR_GRAY2RGB),
    "8uc1": (1, cv2.COLOR_GRAY2RGB),
    "8uc3": (3, cv2.COLOR_BGR2RGB),  # OpenCV's default order
}


_IMREAD_RGB = getattr(cv2, "IMREAD_COLOR_RGB", 0)  # OpenCV >= 4.10 decodes straight to RGB


# libjpeg's DCT scaling: decode at 1/2, 1/4 or 1/8 of the size (OpenCV's IMREAD_REDUCED_*),
# straight to RGB where OpenCV can, like _IMREAD_RGB.
_REDUCED = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}
_REDUCED_RGB = {s: (f & ~cv2.IMREAD_COLOR) | _IMREAD_RGB if _IMREAD_RGB else f for s, f in _REDUCED.items()}
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}  # start-of-frame markers


def jpeg_size_wh(data: Any) -> tuple[int, int] | None:
    """(width, height) from a JPEG's frame header, without decoding; None if it is not a JPEG
    or the header is not found in the first markers."""
    buf = memoryview(_as_u8(data))
    if len(buf) < 4 or buf[0] != 0xFF or buf[1] != 0xD8:
        return None
    pos = 2
    while pos + 9 <= len(buf):
        if buf[pos] != 0xFF:
            return None
        marker = buf[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in _SOF:
            height = buf[pos + 5] << 8 | buf[pos + 6]
            width = buf[pos + 7] << 8 | buf[pos + 8]
            return (width, height) if width and height else None
        if marker == 0xD9 or marker == 0xDA:  # end of image, start of scan: no frame header before
            return None
        pos += 2 + (buf[pos + 2] << 8 | buf[pos + 3])
    return None


def jpeg_scale(source_wh: tuple[int, int], size_wh: tuple[int, int]) -> int:
    """The largest DCT scale (8, 4, 2, else 1) at which a `source_wh` JPEG still decodes to at
    least `size_wh` in both directions (libjpeg rounds a scaled side up)."""
    for scale in (8, 4, 2):
        if -(-source_wh[0] // scale) >= size_wh[0] and -(-source_wh[1] // scale) >= size_wh[1]:
            return scale
    return 1


def _stamp_ns(msg: Any) -> int | None:
    try:
        return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    except AttributeError:
        return None


def _as_u8(data: Any) -> np.ndarray:
    if isinstance(data, np.ndarray):
        return data.view(np.uint8).reshape(-1)
    return np.frombuffer(data, dtype=np.uint8)


def decode_jpeg_or_png(data: bytes | np.ndarray) -> np.ndarray | None:
    """(H,W,3) uint8 RGB from JPEG/PNG bytes, or None when OpenCV cannot decode them."""
    buf = _as_u8(data)
    if buf.size == 0:
        return None
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if bgr is None:
        return None
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def decode_compressed(
    fmt: str,
    data: Any,
    size_wh: tuple[int, int] | None = None,
    *,
    file: str | Path | None = None,
    topic: str | None = None,
    t_ns: int | None = None,
    scaled: bool = False,
) -> np.ndarray:
    """(H,W,3) uint8 RGB from a CompressedImage's `format` and `data`, resized to `size_wh` if given.

    Equals `resize_rgb(decode_image(msg), size_wh)` bit for bit, cheaper: the decoder writes RGB
    itself where OpenCV can (4.10+), else the area resize, which works per channel, runs on the
    BGR output and the channel swap on the smaller image. Each OpenCV call is a GIL round trip
    for a decoding thread, so fewer calls matter as much as fewer cycles.

    `scaled` (opt-in, `irdp-data ingest --jpeg-scaled-decode`): a JPEG at least twice `size_wh`
    is decoded by libjpeg at 1/2, 1/4 or 1/8 of its size (`jpeg_scale`: the largest that still
    covers `size_wh`), then area-resized the rest of the way. Deterministic, and 1.3-3.5x cheaper,
    but not the default's pixels: its DCT-domain downscale differs from decoding in full and
    averaging (docs/ingest.md has the measured differences).
    """
    where = {"file": file, "topic": topic, "t_ns": t_ns}
    if "compresseddepth" in str(fmt).lower():
        raise DecodeError(f"unsupported CompressedImage format {fmt!r} (depth)", **where)
    buf = _as_u8(data)
    flag = _IMREAD_RGB or cv2.IMREAD_COLOR
    if scaled and size_wh is not None:
        source_wh = jpeg_size_wh(buf)
        scale = jpeg_scale(source_wh, size_wh) if source_wh is not None else 1
        if scale > 1:
            flag = _REDUCED_RGB[scale]
    img = cv2.imdecode(buf, flag) if buf.size else None
    if img is None:
        raise DecodeError(f"undecodable {fmt or 'compressed'} image ({len(data)} bytes)", **where)
    if size_wh is not None:
        img = resize_rgb(img, size_wh)
    return img if _IMREAD_RGB else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def decode_image(msg: Any, *, file: str | Path | None = None, topic: str | None = None) -> np.ndarray:
    """(H,W,3) uint8 RGB from a sensor_msgs/CompressedImage (JPEG/PNG) or sensor_msgs/Image.

    Raises DecodeError (naming file, topic and header stamp when given) for bytes that do not
    decode, unsupported encodings and size mismatches.
    """
    where = {"file": file, "topic": topic, "t_ns": _stamp_ns(msg)}
    if hasattr(msg, "format"):  # CompressedImage
        return decode_compressed(msg.format, msg.data, **where)
    encoding = str(msg.encoding).lower()
    if encoding not in RAW_ENCODINGS:
        raise DecodeError(f"unsupported Image encoding {msg.encoding!r} (expected one of rgb8, bgr8, mono8)", **where)
    channels, conversion = RAW_ENCODINGS[encoding]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = _as_u8(msg.data)
    if h <= 0 or w <= 0 or step < w * channels or buf.size < step * h:
        raise DecodeError(f"{encoding} image {w}x{h} step {step} does not fit its {buf.size} data bytes", **where)
    rows = buf[: step * h].reshape(h, step)[:, : w * channels]
    img = rows.reshape(h, w, channels) if channels > 1 else rows
    if conversion is None:
        return np.ascontiguousarray(img)
    return cv2.cvtColor(np.ascontiguousarray(img), conversion)


def resize_rgb(rgb: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """Resize an RGB image to (width, height) with area averaging; a no-op at the same size."""
    width, height = int(size_wh[0]), int(size_wh[1])
    if width <= 0 or height <= 0:
        raise ValueError(f"size_wh: expected positive (width, height), got {size_wh!r}")
    if rgb.shape[1] == width and rgb.shape[0] == height:
        return rgb
    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA)


def encode_image(rgb: np.ndarray, fmt: str = "jpeg", quality: int = 90) -> bytes:
    """JPEG or PNG bytes of an (H,W,3) RGB or (H,W) mono uint8 image (for CompressedImage)."""
    img = rgb if rgb.ndim == 2 else cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if fmt == "jpeg":
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    elif fmt == "png":
        ok, buf = cv2.imencode(".png", img)
    else:
        raise ValueError(f"fmt: expected 'jpeg' or 'png', got {fmt!r}")
    if not ok:
        raise ValueError(f"OpenCV could not encode a {img.shape} image as {fmt}")
    return buf.tobytes()
