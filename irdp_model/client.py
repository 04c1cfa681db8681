"""The robot-side client of `irdp-serve`, and the wire format both sides speak. No torch.

    client = PolicyClient("tcp://127.0.0.1:5555")
    client.reset(seed=0)
    while running:                                  # 10 Hz
        target = client.act(live.latest())          # a LiveObservations row (or an ObsRow)
        robot.command(target.pos_m, target.quat_xyzw)

Transport: ZeroMQ REQ/REP over TCP (pyzmq) with msgpack bodies. Why: one request gets one reply,
which is what a 10 Hz loop does; zmq frames messages and reconnects by itself; a loopback round
trip with a 72x72 PNG observation took ~1 ms (median, benchmarks/serve.py's ping); msgpack
carries bytes natively, so arrays travel as raw little-endian bytes (exact floats, no text round
trip) and images as PNG (lossless, the default) or JPEG bytes. websockets would add an HTTP
handshake and an asyncio loop on both sides for no gain on a point-to-point link.

Messages are msgpack maps with `"v": PROTOCOL_VERSION`; a server answers any other version with
an error naming both. Requests: `{"op": "hello"}`, `{"op": "reset", "seed": int | None}`,
`{"op": "act", "obs": {...}}`, `{"op": "ping", "obs": {...} (optional)}`. Replies: `{"ok": true,
...}` or `{"ok": false, "error": kind, "message": one line}`, plus `hold_pos_m` / `hold_quat_xyzw`
when the robot should hold the observed pose instead (SafetyStop). A REQ socket whose reply does
not come within `timeout_s` is closed and reopened (a half-finished exchange would block it
forever), and the call raises ServerUnavailable.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from irdp_data.errors import IrdpError

__all__ = [
    "PROTOCOL_VERSION",
    "PolicyClient",
    "ServedTarget",
    "ServerError",
    "ServerUnavailable",
    "SafetyStop",
    "pack",
    "unpack",
    "encode_array",
    "decode_array",
    "encode_observation",
]

PROTOCOL_VERSION = 1


class ServerUnavailable(IrdpError):
    """No reply from the policy server (not running, killed, or too slow)."""


class ServerError(IrdpError):
    """The server answered with an error (a bad request, a version mismatch, ...)."""

    def __init__(self, kind: str, message: str) -> None:
        self.kind = kind
        super().__init__(f"policy server: {kind}: {message}")


class SafetyStop(ServerError):
    """The server gave no target but a pose to hold (`hold_pos_m`, `hold_quat_xyzw`).

    kind "safety_stop" (force limit, a non-finite target) or "internal" (the policy step failed):
    the episode is stopped and every act is refused until reset(); "unsafe_target": this step's
    target was outside the workspace box, the episode goes on."""

    def __init__(
        self, message: str, hold_pos_m: np.ndarray, hold_quat_xyzw: np.ndarray, kind: str = "safety_stop"
    ) -> None:
        super().__init__(kind, message)
        self.hold_pos_m, self.hold_quat_xyzw = hold_pos_m, hold_quat_xyzw


@dataclass
class ServedTarget:
    """What to command now (the runner's Target, after the server's safety limits)."""

    pos_m: np.ndarray  # (3,) world TCP target
    quat_xyzw: np.ndarray  # (4,)
    chunk_row: int
    fast_step: int
    refreshed: bool
    limited: list[str] = field(default_factory=list)  # safety limits that changed the target ("max_step", "max_turn")


# --------------------------------------------------------------------------------------------
# Wire format


def pack(obj: dict[str, Any]) -> bytes:
    import msgpack

    return msgpack.packb({"v": PROTOCOL_VERSION, **obj}, use_bin_type=True)


def unpack(data: bytes) -> dict[str, Any]:
    import msgpack

    obj = msgpack.unpackb(data, raw=False)
    if not isinstance(obj, dict):
        raise ValueError(f"expected a msgpack map, got {type(obj).__name__}")
    return obj


_ARRAY_FIELDS = {"dtype": str, "shape": list, "data": bytes}


def encode_array(a: Any) -> dict[str, Any]:
    a = np.ascontiguousarray(a)
    return {
        "dtype": a.dtype.newbyteorder("<").str,
        "shape": list(a.shape),
        "data": a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes(),
    }


def decode_array(d: Any) -> np.ndarray:
    """An `encode_array` map -> a read-only array; ValueError for anything else (it is untrusted)."""
    if not isinstance(d, dict) or not all(isinstance(d.get(k), t) for k, t in _ARRAY_FIELDS.items()):
        raise ValueError("expected an array map {dtype: str, shape: [int], data: bytes}")
    try:
        dtype = np.dtype(d["dtype"]) if len(d["dtype"]) <= 8 else None
    except (TypeError, ValueError, SyntaxError):  # numpy parses some strings as Python ("(1,")
        dtype = None
    if dtype is None:
        raise ValueError(f"array dtype {d['dtype']!r:.20}: not a numpy dtype")
    if dtype.kind not in "fiub" or dtype.itemsize > 8:
        raise ValueError(f"array dtype {dtype}: expected numbers of at most 8 bytes")
    shape = d["shape"]
    if len(shape) > 8 or not all(isinstance(n, int) and n >= 0 for n in shape):
        raise ValueError(f"array shape {shape!r:.40}: expected at most 8 sizes >= 0")
    a = np.frombuffer(d["data"], dtype=dtype)  # ValueError when the bytes are not whole items
    return a.reshape(shape)


def encode_image(rgb: np.ndarray, fmt: str, jpeg_quality: int) -> dict[str, Any]:
    from irdp_data.images import encode_image as encode

    rgb = np.asarray(rgb)
    return {"fmt": fmt, "data": encode(rgb, fmt, jpeg_quality), "shape": list(rgb.shape)}


def encode_observation(obs: Any, image_format: str = "png", jpeg_quality: int = 90) -> dict[str, Any]:
    """A LiveObservations row (dict with the dataset's keys) or an ObsRow-like object -> wire map.

    A row carries wrench_tcp and wrench_world (the server picks the policy's); an ObsRow carries
    the policy's wrench already."""
    if isinstance(obs, dict):
        out = {
            "tcp_pos_m": encode_array(obs["tcp_pos"]),
            "tcp_quat_xyzw": encode_array(obs["tcp_quat"]),
            "wrench_tcp": encode_array(obs["wrench_tcp"]),
            "wrench_world": encode_array(obs["wrench_world"]),
        }
        image = obs.get("camera0_rgb")
        if "t_ns" in obs:
            out["t_ns"] = int(obs["t_ns"])
    else:
        out = {
            "tcp_pos_m": encode_array(obs.tcp_pos_m),
            "tcp_quat_xyzw": encode_array(obs.tcp_quat_xyzw),
            "wrench": encode_array(obs.wrench),
        }
        image = obs.image
    if image is not None:
        out["image"] = encode_image(image, image_format, jpeg_quality)
    return out


# --------------------------------------------------------------------------------------------
# The client


class PolicyClient:
    """A 10 Hz loop's handle on `irdp-serve`: hello / reset / act, one request at a time."""

    def __init__(
        self,
        endpoint: str = "tcp://127.0.0.1:5555",
        timeout_s: float = 2.0,
        image_format: str = "png",
        jpeg_quality: int = 90,
    ) -> None:
        """`timeout_s`: how long a reply may take before ServerUnavailable (the first act also
        warms the model up); `image_format`: png (lossless, default) or jpeg (smaller, lossy:
        the policy then sees other pixels than the dataset stored)."""
        import zmq

        if image_format not in ("png", "jpeg"):
            raise ValueError(f"image_format: expected png or jpeg, got {image_format!r}")
        self.endpoint, self.timeout_ms = endpoint, max(1, round(timeout_s * 1000))
        self.image_format, self.jpeg_quality = image_format, jpeg_quality
        self._ctx = zmq.Context.instance()
        self._sock: Any = None
        self._info: dict[str, Any] | None = None
        self._open()

    def _open(self) -> None:
        import zmq

        if self._sock is not None:
            self._sock.close(linger=0)
        self._sock = self._ctx.socket(zmq.REQ)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.connect(self.endpoint)

    def request(self, op: str, **fields: Any) -> dict[str, Any]:
        """One exchange; the reply map (ok) or ServerError / ServerUnavailable."""
        import zmq

        self._sock.send(pack({"op": op, **fields}))
        if not self._sock.poll(self.timeout_ms, zmq.POLLIN):
            self._open()  # the REQ socket waits for this reply forever otherwise
            raise ServerUnavailable(
                f"policy server {self.endpoint}: no reply to {op!r} within {self.timeout_ms / 1000:g} s "
                "(is irdp-serve running there?)"
            )
        reply = unpack(self._sock.recv())
        if not reply.get("ok"):
            kind, message = str(reply.get("error", "error")), str(reply.get("message", ""))
            if "hold_pos_m" in reply:
                hold = decode_array(reply["hold_pos_m"]), decode_array(reply["hold_quat_xyzw"])
                raise SafetyStop(message, *hold, kind=kind)
            raise ServerError(kind, message)
        return reply

    def hello(self) -> dict[str, Any]:
        """The server's policy (variant, step, window), inference settings and safety limits."""
        if self._info is None:
            self._info = self.request("hello")
        return self._info

    def reset(self, seed: int | None = None) -> None:
        """A new episode: the runner's history cleared, its noise reseeded (a safety stop lifted)."""
        self.request("reset", seed=None if seed is None else int(seed))

    def act(self, observation: Any) -> ServedTarget:
        """One control step: the observation row in, the target to command out."""
        reply = self.request("act", obs=encode_observation(observation, self.image_format, self.jpeg_quality))
        t = reply["target"]
        return ServedTarget(
            decode_array(t["pos_m"]).copy(),
            decode_array(t["quat_xyzw"]).copy(),
            int(t["chunk_row"]),
            int(t["fast_step"]),
            bool(t["refreshed"]),
            list(reply.get("limited", [])),
        )

    def ping(self, observation: Any = None) -> None:
        """A round trip without a policy step (with an observation: encoded, sent and decoded as
        by act): is the server there, and what does the transport cost."""
        fields = (
            {}
            if observation is None
            else {"obs": encode_observation(observation, self.image_format, self.jpeg_quality)}
        )
        self.request("ping", **fields)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close(linger=0)
            self._sock = None

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
