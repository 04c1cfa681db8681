"""A seeded fuzz of irdp-serve's socket: mutated and malformed messages over real ZeroMQ on
127.0.0.1. After each one the server must have answered, no ok reply may carry a non-finite or
out-of-workspace target, no failure may be an internal one, and a valid episode is still served."""

from __future__ import annotations

import copy
import math
import struct
from collections import Counter
from typing import Any

import numpy as np
import pytest
from server_messages import act, assert_safe, exchange, observation, png_bomb
from tiny_policies import random_rows

zmq = pytest.importorskip("zmq")

from irdp_data.images import encode_image  # noqa: E402
from irdp_model.client import pack  # noqa: E402
from irdp_model.serve import SafetyConfig  # noqa: E402

SEED = 26
N_MESSAGES = 120
CHECK_EVERY = 12  # a reset and a valid act after this many mutants
EXPECTED_ERRORS = {"bad_request", "bad_value", "bad_image", "version", "safety_stop", "unsafe_target"}

ODD_VALUES: list[Any] = [None, 0, -1, 2**63 - 1, -(2**63), 1.5, math.nan, math.inf, "x", b"\x00" * 9, [], {}, [1, 2, 3]]
ODD_VALUES += [{"a": 1}, True, "<f8", "|V8", "O", "(2,)f8", "(1,", ">f4", [2**40], [-1], [3, 3, 3, 3, 3, 3, 3, 3, 3]]
ODD_NUMBERS = [math.nan, math.inf, -math.inf, 1e39, -1e39, 1e6, -1e6, 1e5 + 1, 1e4 + 1, 5e-7, 0.0, 2.0**-1074]


def _jpeg_header(width: int, height: int) -> bytes:
    """A JPEG start and frame header declaring width x height, and nothing decodable after it."""
    sof = struct.pack(">BHHB", 8, height, width, 3) + bytes([1, 0x11, 0, 2, 0x11, 0, 3, 0x11, 0])
    return b"\xff\xd8\xff\xc0" + struct.pack(">H", len(sof) + 2) + sof + b"\xff\xd9"


def _flipped(rng: np.random.Generator, data: bytes) -> bytes:
    out = bytearray(data)
    for k in rng.integers(0, max(1, len(out)), 8 if out else 0):
        out[k] ^= 0xFF
    return bytes(out)


IMAGE_MUTANTS = [  # (rng, image bytes) -> new image bytes
    lambda rng, data: data[: int(rng.integers(len(data) + 1))],  # truncated
    lambda rng, data: _flipped(rng, data),  # damaged
    lambda rng, data: png_bomb(20000, 20000),  # 1.2 GB of pixels in 0.39 MB
    lambda rng, data: _jpeg_header(65500, 65500),
    lambda rng, data: _jpeg_header(int(rng.integers(1, 5000)), 0),  # a height the header leaves to later
    lambda rng, data: encode_image(rng.integers(0, 255, (int(rng.integers(1, 40)), 3, 3), np.uint8), "png"),
    lambda rng, data: encode_image(rng.integers(0, 255, (5, 7), np.uint8), "jpeg"),  # greyscale, another size
    lambda rng, data: bytes(int(rng.integers(0, 2_000_000))),  # large and not an image
]


def _image_mutant(rng: np.random.Generator, image: dict[str, Any]) -> None:
    choice = int(rng.integers(len(IMAGE_MUTANTS) + 1))
    if choice == len(IMAGE_MUTANTS):
        image["fmt"] = {"png": "jpeg", "jpeg": "png"}.get(image.get("fmt"), "png")  # bytes of the other format
    else:
        image["data"] = IMAGE_MUTANTS[choice](rng, image["data"])


def _obs_mutant(rng: np.random.Generator, obs: dict[str, Any]) -> None:
    """One change to the observation map (earlier changes may have broken it already)."""
    key = str(rng.choice(sorted(obs)))
    value, choice = obs[key], int(rng.integers(8))  # 0: delete, 1: replace, 2: a sub-field, 3-7: values
    data = value.get("data") if isinstance(value, dict) else None
    is_array = isinstance(data, bytes) and len(data) % 8 == 0 and value.get("dtype") == "<f8"
    if key == "image" and isinstance(data, bytes) and choice > 2:
        _image_mutant(rng, value)
    elif choice == 0:
        del obs[key]
    elif choice == 1 or not isinstance(value, dict) or not value:
        obs[key] = copy.deepcopy(ODD_VALUES[int(rng.integers(len(ODD_VALUES)))])
    elif choice == 2 or not is_array:
        value[str(rng.choice(sorted(value)))] = copy.deepcopy(ODD_VALUES[int(rng.integers(len(ODD_VALUES)))])
    else:  # one number odd, sent as float64 or float32 (where 1e39 becomes inf)
        values = np.frombuffer(value["data"], "<f8").copy()
        values[int(rng.integers(len(values)))] = ODD_NUMBERS[int(rng.integers(len(ODD_NUMBERS)))]
        if choice < 6:
            value["data"] = values.tobytes()
        else:
            with np.errstate(over="ignore"):
                value.update(dtype="<f4", data=values.astype("<f4").tobytes())


def _mutant(rng: np.random.Generator, row: Any) -> list[bytes]:
    """One malformed or mutated message (its frames)."""
    request: dict[str, Any] = {"op": "act", "obs": observation(row)}
    choice = int(rng.integers(12))  # 0-3: the message itself, 4-11: its observation
    if choice == 0:
        return [rng.bytes(int(rng.integers(0, 300)))]
    if choice == 1:
        data = bytearray(pack(request))
        for k in rng.integers(0, len(data), int(rng.integers(1, 20))):
            data[k] = int(rng.integers(256))
        return [bytes(data[: int(rng.integers(1, len(data) + 1))])]
    if choice == 2:
        return [pack(request)] * int(rng.integers(2, 5))
    if choice == 3:
        field = str(rng.choice(["v", "op", "obs", "seed"]))
        request.update(op=str(rng.choice(["act", "reset", "ping", "hello"])))
        request[field] = copy.deepcopy(ODD_VALUES[int(rng.integers(len(ODD_VALUES)))])
        return [pack(request) if field != "v" else _pack_raw(request)]
    for _ in range(int(rng.integers(1, 3))):
        _obs_mutant(rng, request["obs"])
    return [pack(request)]


def _pack_raw(request: dict[str, Any]) -> bytes:
    """A request whose protocol version is the mutant's own (`pack` would set it)."""
    import msgpack

    return msgpack.packb(request, use_bin_type=True)


def test_fuzzed_messages_never_stop_the_server_nor_get_an_unsafe_target(serve) -> None:
    server = serve(SafetyConfig())  # the defaults: force, step limits and the checkpoint's box
    box = server.safety.box
    assert box is not None
    rng = np.random.default_rng(SEED)
    rows = random_rows(8, seed=5)
    kinds: Counter[str] = Counter()
    for i in range(N_MESSAGES):
        reply = exchange(server.endpoint, _mutant(rng, rows[i % len(rows)]))
        assert_safe(reply, box)
        kinds["ok" if reply["ok"] else reply["error"]] += 1
        if i % CHECK_EVERY == CHECK_EVERY - 1:
            assert exchange(server.endpoint, [pack({"op": "reset", "seed": 0})])["ok"] is True
            valid = act(server.endpoint, observation(rows[0]))
            assert_safe(valid, box)
            assert valid["ok"] is True, valid
    unexpected = set(kinds) - EXPECTED_ERRORS - {"ok"}
    assert not unexpected, f"replies of kinds {unexpected} among {dict(kinds)}"
    assert kinds["bad_request"] > 10 and kinds["bad_value"] > 5 and kinds["bad_image"] > 3, dict(kinds)
