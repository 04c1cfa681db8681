"""Camera messages to RGB pixels, and the one resize the project uses.

The ingest and the closed-loop evaluation both go through `decode_image` / `resize_rgb`, so the
policy sees the same pixels in training and in simulation. Pure apart from the codecs.

Only JPEG and PNG are decoded, told by their first bytes. Their declared size is read from the
header and refused above `MAX_IMAGE_PIXELS` before anything is allocated. JPEGs are decoded by
libjpeg-turbo through simplejpeg in strict mode: a frame whose entropy-coded data does not decode
cleanly (libjpeg's "Corrupt JPEG data" / "Premature end" warnings, which OpenCV only prints) is a
`DamagedImageError`. Its pixels equal OpenCV's `imdecode` bit for bit (same library, same
IDCT and upsampling), scaled decoding included.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import simplejpeg

from irdp_data.errors import DecodeError

__all__ = [
    "DamagedImageError",
    "MAX_IMAGE_PIXELS",
    "encoded_size_wh",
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


_IMREAD_RGB = getattr(cv2, "IMREAD_COLOR_RGB", 0)  # OpenCV >= 4.10 decodes straight to RGB (PNG)
MAX_IMAGE_PIXELS = 50_000_000  # a frame declaring more is refused before decoding (8K UHD is 33 MP)
_JPEG_MAGIC = b"\xff\xd8"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class DamagedImageError(DecodeError):
    """An image whose data is damaged (libjpeg recovered from corrupt entropy-coded data or a
    premature end): refused, or with --salvage replaced by the frame before it."""


def jpeg_size_wh(data: Any) -> tuple[int, int] | None:
    """(width, height) from a JPEG's header (libjpeg reads it, nothing is decoded); None if it is
    not a JPEG or its header does not parse."""
    buf = _as_u8(data)
    if bytes(buf[:2]) != _JPEG_MAGIC:
        return None
    try:
        height, width, _, _ = simplejpeg.decode_jpeg_header(buf, strict=False)
    except (ValueError, KeyError):  # KeyError: a header too short to name its subsampling
        return None
    return (int(width), int(height)) if width and height else None


def _png_size_wh(buf: np.ndarray) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR chunk, which the format requires first."""
    if buf.size < 24 or bytes(buf[12:16]) != b"IHDR":
        return None
    width, height = (int.from_bytes(bytes(buf[i : i + 4]), "big") for i in (16, 20))
    return (width, height) if width and height else None


def encoded_size_wh(data: Any) -> tuple[int, int] | None:
    """(width, height) a JPEG or PNG declares in its header, without decoding; None for
    anything else or a header that does not parse."""
    buf = _as_u8(data)
    if bytes(buf[:8]) == _PNG_MAGIC:
        return _png_size_wh(buf)
    return jpeg_size_wh(buf)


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
    """(H,W,3) uint8 RGB from JPEG/PNG bytes, or None when they do not decode (`decode_compressed`'s
    checks: a size cap before decoding, damaged JPEG data refused)."""
    try:
        return decode_compressed("", data)
    except DecodeError:
        return None


def decode_compressed(
    fmt: str,
    data: Any,
    size_wh: tuple[int, int] | None = None,
    *,
    file: str | Path | None = None,
    topic: str | None = None,
    t_ns: int | None = None,
    scaled: bool = False,
    strict: bool = True,
) -> np.ndarray:
    """(H,W,3) uint8 RGB from a CompressedImage's `format` and `data`, resized to `size_wh` if given.

    Equals `resize_rgb(decode_image(msg), size_wh)` bit for bit. The kind is told by the first
    bytes (JPEG or PNG, whatever `fmt` says); the declared size is checked against
    `MAX_IMAGE_PIXELS` first. `strict` (the default): a JPEG with damaged data is a
    `DamagedImageError`; False keeps libjpeg's best effort (a salvaged frame).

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
    what = f"{fmt or 'compressed'} image ({buf.size} bytes)"
    source_wh = encoded_size_wh(buf)
    if source_wh is None:
        known = bytes(buf[:2]) == _JPEG_MAGIC or bytes(buf[:8]) == _PNG_MAGIC
        raise DecodeError(
            f"undecodable {what}: {'its header does not parse' if known else 'not a JPEG or PNG'}", **where
        )
    if source_wh[0] * source_wh[1] > MAX_IMAGE_PIXELS:
        raise DecodeError(
            f"{what} declares {source_wh[0]}x{source_wh[1]} pixels: expected at most {MAX_IMAGE_PIXELS}", **where
        )
    if bytes(buf[:2]) == _JPEG_MAGIC:
        img = _decode_jpeg(buf, source_wh, size_wh if scaled else None, strict, what, where)
    else:
        img = cv2.imdecode(buf, _IMREAD_RGB or cv2.IMREAD_COLOR)
        if img is None:
            raise DecodeError(f"undecodable {what}", **where)
        if not _IMREAD_RGB:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return resize_rgb(img, size_wh) if size_wh is not None else img


def _decode_jpeg(
    buf: np.ndarray,
    source_wh: tuple[int, int],
    scaled_to_wh: tuple[int, int] | None,
    strict: bool,
    what: str,
    where: dict[str, Any],
) -> np.ndarray:
    """RGB pixels of a JPEG, at 1/scale of its size when `scaled_to_wh` allows (`jpeg_scale`)."""
    scale = jpeg_scale(source_wh, scaled_to_wh) if scaled_to_wh is not None else 1
    min_w, min_h = -(-source_wh[0] // scale), -(-source_wh[1] // scale)
    try:
        return simplejpeg.decode_jpeg(
            buf, colorspace="RGB", min_width=min_w, min_height=min_h, min_factor=scale, strict=strict
        )
    except (ValueError, KeyError) as err:
        reason = " ".join(str(err).split())
    if strict:
        try:  # libjpeg recovers from damaged data with a warning, which strict mode turns into an error
            simplejpeg.decode_jpeg(buf, colorspace="RGB", min_factor=8, strict=False)
        except (ValueError, KeyError):
            pass
        else:
            raise DamagedImageError(f"damaged {what}: {reason}", **where)
    raise DecodeError(f"undecodable {what}: {reason}", **where)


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
