"""Raw requests to a running irdp-serve, and the check every reply must pass (tests/eval)."""

from __future__ import annotations

import struct
import zlib
from typing import Any

import numpy as np
import zmq

from irdp_model.client import decode_array, encode_observation, pack, unpack

REPLY_TIMEOUT_MS = 20_000  # a bound for a busy machine: a server that died never answers


def exchange(endpoint: str, frames: list[bytes]) -> dict[str, Any] | None:
    """Send one (possibly multi-frame) message on a fresh REQ socket; the reply map, or None if none came."""
    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    try:
        sock.send_multipart(frames)
        if not sock.poll(REPLY_TIMEOUT_MS, zmq.POLLIN):
            return None
        return unpack(sock.recv())
    finally:
        sock.close(linger=0)


def act(endpoint: str, obs: dict[str, Any]) -> dict[str, Any] | None:
    return exchange(endpoint, [pack({"op": "act", "obs": obs})])


def observation(row: Any) -> dict[str, Any]:
    """The wire map of an ObsRow, as PolicyClient sends it."""
    return encode_observation(row)


def assert_safe(reply: dict[str, Any] | None, box: tuple[np.ndarray, np.ndarray]) -> None:
    """The server's rule: a reply came, and an ok reply's target is finite and inside `box`."""
    assert isinstance(reply, dict), "no reply: the server stopped serving"
    if not reply.get("ok") or "target" not in reply:
        assert reply.get("ok") is True or isinstance(reply.get("message"), str), reply
        return
    pos, quat = decode_array(reply["target"]["pos_m"]), decode_array(reply["target"]["quat_xyzw"])
    assert np.all(np.isfinite(pos)) and np.all(np.isfinite(quat)), reply
    assert np.all(pos >= box[0]) and np.all(pos <= box[1]), (pos, box)


def png_bomb(width: int, height: int) -> bytes:
    """A valid greyscale PNG of zeros, width x height, built without compressing the pixels: one
    deflate block of 100 zero rows (full flush: no reference before it) repeated, then a checksum."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    rows = 100
    assert height % rows == 0
    deflate = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = deflate.compress(bytes((width + 1) * rows)) + deflate.flush(zlib.Z_FULL_FLUSH)  # filter byte + pixels
    final = zlib.compressobj(9, zlib.DEFLATED, -15).flush()  # an empty last block
    n = (width + 1) * height
    adler = (n % 65521) << 16 | 1  # Adler-32 of n zero bytes
    idat = b"\x78\xda" + block * (height // rows) + final + struct.pack(">I", adler)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)  # 8-bit greyscale
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
