"""The policy server's rule, one kind of input at a time, over real ZeroMQ sockets on 127.0.0.1:
no reply is ok with a non-finite or out-of-bounds target, and a bad message never stops it."""

from __future__ import annotations

import resource
from pathlib import Path

import numpy as np
import pytest
import torch
from server_messages import act, assert_safe, exchange, observation, png_bomb
from tiny_policies import random_rows

zmq = pytest.importorskip("zmq")

from irdp_data.errors import CheckpointError  # noqa: E402
from irdp_model.client import PolicyClient, SafetyStop, encode_array, pack  # noqa: E402
from irdp_model.inference import InferenceConfig, make_runner  # noqa: E402
from irdp_model.policy import Policy  # noqa: E402
from irdp_model.serve import PolicyServer, SafetyConfig  # noqa: E402

TIMEOUT_S = 60.0


def _valid_act_is_served(endpoint: str) -> None:
    with PolicyClient(endpoint, timeout_s=TIMEOUT_S) as client:
        client.reset(0)
        assert client.act(random_rows(1, seed=0)[0]).pos_m.shape == (3,)


def test_a_two_frame_message_is_an_error_and_the_server_keeps_serving(serve) -> None:
    server = serve()
    reply = exchange(server.endpoint, [pack({"op": "hello"}), b"second frame"])
    assert reply is not None and reply["ok"] is False and reply["error"] == "bad_request"
    assert "expected one frame, got 2" in reply["message"]
    _valid_act_is_served(server.endpoint)


def _act_with(**fields: object) -> bytes:
    obs = observation(random_rows(1, seed=0)[0])
    obs.update(fields)
    return pack({"op": "act", "obs": obs})


@pytest.mark.parametrize(
    "message, kind, says",
    [
        (b"", "bad_request", "not a msgpack map"),
        (b"\x91" * 100_000 + b"\xc0", "bad_request", "not a msgpack map"),  # nested 100000 deep
        (pack({"op": "act", "obs": [1, 2]}), "bad_request", "expected an 'obs' map"),
        (pack({"op": "reset", "seed": 2**64 - 1}), "bad_request", "seed must be an int in [0, 2^63)"),
        (_act_with(tcp_pos_m={"dtype": "<f8", "shape": [3], "data": bytes(8 * 10**6)}), "bad_request", "tcp_pos_m"),
        (_act_with(wrench={"dtype": "|O", "shape": [6], "data": bytes(48)}), "bad_request", "expected numbers"),
        (_act_with(wrench={"dtype": "(1,", "shape": [6], "data": bytes(48)}), "bad_request", "not a numpy dtype"),
        (_act_with(tcp_quat_xyzw={"dtype": "<f8", "shape": [-1], "data": bytes(32)}), "bad_request", "sizes >= 0"),
        (_act_with(tcp_quat_xyzw={"dtype": "<f8", "shape": [4], "data": bytes(32)}), "bad_value", "no direction"),
        (_act_with(image={"fmt": "bmp", "data": b"BM"}), "bad_image", "expected an image"),
    ],
    ids=[
        "empty",
        "nested",
        "obs-list",
        "seed-2^64",
        "8MB",
        "object-dtype",
        "python-dtype",
        "shape-1",
        "zero-quat",
        "bmp",
    ],
)
def test_each_malformed_message_gets_its_error_reply(serve, message: bytes, kind: str, says: str) -> None:
    server = serve()
    reply = exchange(server.endpoint, [message])
    assert reply is not None and reply["ok"] is False and reply["error"] == kind and says in reply["message"], reply


def test_an_oversized_frame_is_dropped_unread_and_the_server_keeps_serving(serve) -> None:
    from irdp_model.serve import MAX_MESSAGE_BYTES

    server = serve()
    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(server.endpoint)
    try:
        sock.send(bytes(MAX_MESSAGE_BYTES + 1))
        assert not sock.poll(2000, zmq.POLLIN)  # ZeroMQ dropped the connection: nothing is ever read
    finally:
        sock.close(linger=0)
    _valid_act_is_served(server.endpoint)


def test_a_torque_overflowing_float32_is_refused_and_does_not_poison_the_episode(serve, tiny_checkpoint) -> None:
    server = serve()
    rows = random_rows(4, seed=7)
    local = make_runner(Policy.load(tiny_checkpoint), InferenceConfig(seed=0))
    local.reset(3)
    with PolicyClient(server.endpoint, timeout_s=TIMEOUT_S) as client:
        client.reset(3)
        for k, row in enumerate(rows):
            if k == 2:  # finite in float64, inf in float32, with |F| = 1 N
                bad = observation(row)
                bad["wrench"]["data"] = np.array([1.0, 0, 0, 1e39, 0, 0], "<f8").tobytes()
                reply = act(server.endpoint, bad)
                assert reply["error"] == "bad_value" and "1e+39" in reply["message"], reply
            got, want = client.act(row), local.act(row)  # the runner never saw the refused row
            assert np.array_equal(got.pos_m, want.pos_m) and np.all(np.isfinite(got.pos_m))


def test_an_absurd_observed_position_never_comes_back_as_a_target(serve) -> None:
    server = serve(SafetyConfig())  # the defaults: the box from the checkpoint's training range
    lo, hi = (np.asarray(server.info["safety"][k]) for k in ("workspace_min_m", "workspace_max_m"))
    # the tiny checkpoint's normaliser spans +-0.3 m on every proprioception dimension; margin 0.1 m
    np.testing.assert_allclose(lo, [-0.4] * 3, atol=1e-6)
    np.testing.assert_allclose(hi, [0.4] * 3, atol=1e-6)
    row = random_rows(1, seed=0)[0]
    for pos in ([1e6, 0.0, 0.1], [1e39, 0.0, 0.1], [0.0, 0.5, 0.1]):  # 0.5 m: outside the box only
        obs = observation(row)
        obs["tcp_pos_m"] = encode_array(np.array(pos))
        reply = act(server.endpoint, obs)
        assert reply["ok"] is False and reply["error"] == "bad_value" and "observed position" in reply["message"]
    assert_safe(act(server.endpoint, observation(row)), (lo, hi))


def test_a_failed_policy_step_stops_the_episode_with_a_pose_to_hold(serve) -> None:
    server = serve()
    with torch.no_grad():  # weights turned NaN in memory after loading (a NaN checkpoint is refused on load)
        for p in server.runner.policy.model.parameters():
            p.fill_(float("nan"))
    rows = random_rows(2, seed=1)
    with PolicyClient(server.endpoint, timeout_s=TIMEOUT_S) as client:
        client.reset(0)
        with pytest.raises(SafetyStop, match="the policy step failed") as stop:
            client.act(rows[0])
        assert stop.value.kind == "internal"
        np.testing.assert_array_equal(stop.value.hold_pos_m, rows[0].tcp_pos_m)
        with pytest.raises(SafetyStop, match="episode stopped"):
            client.act(rows[1])  # refused before the policy runs again


def _with_position_range(server, lo_m: float, hi_m: float) -> None:
    """The served policy's action normaliser with its position dimensions spanning [lo_m, hi_m]."""
    from irdp_model.normalizer import Normalizer
    from irdp_model.windows import action_layout

    policy = server.runner.policy
    stats = {k: (lo.copy(), hi.copy()) for k, (lo, hi) in policy.normalizer.stats.items()}
    first = action_layout(policy.config.window)["pose"].start  # the pose action starts with x, y, z
    pos = np.arange(first, first + 3)
    stats["action"][0][:, pos], stats["action"][1][:, pos] = lo_m, hi_m
    policy.normalizer = Normalizer(stats)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the overflow this test makes on purpose
def test_a_target_outside_the_box_or_non_finite_is_refused(serve) -> None:
    server = serve(SafetyConfig(force_limit_n=None, max_step_m=None, max_turn_rad=None))
    rows = random_rows(3, seed=2)
    with PolicyClient(server.endpoint, timeout_s=TIMEOUT_S) as client:
        client.reset(0)
        _with_position_range(server, -1e3, 1e3)  # finite targets hundreds of metres away
        with pytest.raises(SafetyStop, match="outside the workspace") as refused:
            client.act(rows[0])
        assert refused.value.kind == "unsafe_target"
        _with_position_range(server, -3e38, 3e38)  # a span that overflows float32: inf targets
        with pytest.raises(SafetyStop, match="non-finite target") as stop:
            client.act(rows[1])  # the episode went on after the refused target
        assert stop.value.kind == "safety_stop"
        with pytest.raises(SafetyStop, match="episode stopped"):
            client.act(rows[2])


def test_a_pixel_bomb_is_refused_from_its_header_without_decoding(serve) -> None:
    server = serve()
    bomb = png_bomb(20000, 20000)  # 1.2 GB as BGR pixels, 0.39 MB as a PNG
    assert len(bomb) < 400_000
    obs = observation(random_rows(1, seed=0)[0])
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    for fmt, data in (("png", bomb), ("jpeg", bomb), ("png", b"BM" + bomb[2:])):
        obs["image"] = {"fmt": fmt, "data": data}
        reply = act(server.endpoint, obs)
        assert reply["ok"] is False and reply["error"] == "bad_image", reply
    obs["image"]["data"] = bomb
    obs["image"]["fmt"] = "png"
    assert "20000x20000 pixels, over the cap" in act(server.endpoint, obs)["message"]
    grown_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak_kib) / 1024
    assert grown_mib < 100, f"peak memory grew by {grown_mib:.0f} MiB"
    _valid_act_is_served(server.endpoint)


def test_a_checkpoint_with_nan_weights_is_refused_by_the_server(tiny_checkpoint: Path, capsys) -> None:
    from safetensors.torch import load_file, save_file

    from irdp_model.serve import main

    weights = tiny_checkpoint / "model.safetensors"
    tensors = load_file(str(weights))
    name = sorted(k for k, t in tensors.items() if t.is_floating_point())[-1]
    tensors[name].view(-1)[0] = float("nan")
    save_file(tensors, str(weights), metadata={"format": "irdp-policy", "version": "1"})
    with pytest.raises(CheckpointError, match=f"weight {name} holds 1 NaN or inf"):
        PolicyServer.from_checkpoint(str(tiny_checkpoint), InferenceConfig(), SafetyConfig())
    assert main(["--checkpoint", str(tiny_checkpoint), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"weight {name} holds 1 NaN or inf" in err and "Traceback" not in err
