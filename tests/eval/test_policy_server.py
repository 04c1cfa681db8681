"""irdp-serve and its client over real ZeroMQ sockets on 127.0.0.1 (OS-chosen ports), a tiny policy."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from tiny_policies import random_rows

zmq = pytest.importorskip("zmq")

from irdp_data.errors import ConfigError  # noqa: E402
from irdp_model.client import PolicyClient, SafetyStop, ServerError, ServerUnavailable, pack, unpack  # noqa: E402
from irdp_model.inference import InferenceConfig, make_runner  # noqa: E402
from irdp_model.policy import Policy  # noqa: E402
from irdp_model.serve import SafetyConfig  # noqa: E402

TIMEOUT_S = 60.0  # the client's default (2 s, a robot's) is no bound for a test on a busy machine


def test_served_targets_equal_the_in_process_runner(serve, tiny_checkpoint: Path) -> None:
    server = serve()
    rows = random_rows(9, seed=3)
    local = make_runner(Policy.load(tiny_checkpoint), InferenceConfig(seed=0))
    local.reset(5)
    with PolicyClient(server.endpoint, timeout_s=TIMEOUT_S) as client:
        info = client.hello()
        assert info["protocol"] == 1 and info["policy"]["wrench_key"] == "wrench_tcp"
        client.reset(5)
        for row in rows:
            remote, mine = client.act(row), local.act(row)
            assert np.array_equal(remote.pos_m, mine.pos_m) and np.array_equal(remote.quat_xyzw, mine.quat_xyzw)
            assert (remote.chunk_row, remote.fast_step, remote.refreshed) == (
                mine.chunk_row,
                mine.fast_step,
                mine.refreshed,
            )
        assert remote.limited == []


def test_a_live_row_is_served_with_the_policys_wrench(serve, tiny_checkpoint: Path) -> None:
    server = serve()
    obs = random_rows(1, seed=1)[0]
    row = {
        "camera0_rgb": obs.image,
        "tcp_pos": obs.tcp_pos_m.astype(np.float32),
        "tcp_quat": obs.tcp_quat_xyzw.astype(np.float32),
        "wrench_tcp": obs.wrench.astype(np.float32),
        "wrench_world": np.zeros(6, np.float32),
        "t_ns": np.int64(5),
    }
    local = make_runner(Policy.load(tiny_checkpoint), InferenceConfig(seed=0))
    from irdp_model.deploy_rows import obs_row

    with PolicyClient(server.endpoint, timeout_s=TIMEOUT_S) as client:
        client.reset(0)
        got = client.act(row)
    want = local.act(obs_row(row, "wrench_tcp", True))
    assert np.array_equal(got.pos_m, want.pos_m)


def test_a_bad_message_gets_a_clear_error_and_the_server_keeps_serving(serve) -> None:
    server = serve()
    sock = zmq.Context.instance().socket(zmq.REQ)
    sock.connect(server.endpoint)
    try:
        sock.send(b"\xc1 not msgpack")
        reply = unpack(sock.recv())
        assert reply["ok"] is False and reply["error"] == "bad_request" and "msgpack" in reply["message"]
        sock.send(pack({"op": "hello", "v": 99}))
        reply = unpack(sock.recv())
        assert reply["error"] == "version" and "99" in reply["message"]
        sock.send(pack({"op": "act", "obs": {"tcp_pos_m": 3}}))
        reply = unpack(sock.recv())
        assert reply["error"] == "bad_request" and "observation field" in reply["message"]
    finally:
        sock.close(linger=0)
    with PolicyClient(server.endpoint, timeout_s=TIMEOUT_S) as client:
        with pytest.raises(ServerError, match="unknown op"):
            client.request("jump")
        client.reset(0)
        assert client.act(random_rows(1, seed=0)[0]).pos_m.shape == (3,)


def test_force_limit_stops_the_episode_until_reset(serve) -> None:
    server = serve(SafetyConfig(force_limit_n=4.0, max_step_m=None))
    calm, hard = random_rows(2, seed=0)
    calm.wrench[:3] = [1.0, 0.0, 0.0]
    hard.wrench[:3] = [0.0, 3.0, 4.0]  # |F| = 5 N
    with PolicyClient(server.endpoint, timeout_s=TIMEOUT_S) as client:
        client.reset(0)
        client.act(calm)
        with pytest.raises(SafetyStop, match="force 5.0 N over the 4 N limit") as stop:
            client.act(hard)
        np.testing.assert_array_equal(stop.value.hold_pos_m, hard.tcp_pos_m)
        with pytest.raises(SafetyStop, match="reset"):
            client.act(calm)  # stays stopped
        client.reset(0)
        client.act(calm)


def test_workspace_and_step_limits_bound_the_target(serve) -> None:
    rows = random_rows(3, seed=2)
    server = serve(SafetyConfig(force_limit_n=None, max_step_m=1e-4))
    with PolicyClient(server.endpoint, timeout_s=TIMEOUT_S) as client:
        client.reset(0)
        for row in rows:
            t = client.act(row)
            assert np.linalg.norm(t.pos_m - row.tcp_pos_m) <= 1e-4 + 1e-12
            assert t.limited == ["max_step"]
    server = serve(SafetyConfig(force_limit_n=None, max_step_m=None, max_turn_rad=1e-3))
    with PolicyClient(server.endpoint, timeout_s=TIMEOUT_S) as client:
        client.reset(0)
        for row in rows:
            t = client.act(row)
            dot = abs(float(np.dot(t.quat_xyzw, row.tcp_quat_xyzw / np.linalg.norm(row.tcp_quat_xyzw))))
            assert 2 * np.arccos(min(1.0, dot)) == pytest.approx(1e-3, abs=1e-6) and t.limited == ["max_turn"]
    # a box around the observed positions only: every target (a move of millimetres) leaves it
    lo, hi = tuple(rows[0].tcp_pos_m - 1e-6), tuple(rows[0].tcp_pos_m + 1e-6)
    server = serve(SafetyConfig(force_limit_n=None, workspace_min_m=lo, workspace_max_m=hi, max_step_m=None))
    with PolicyClient(server.endpoint, timeout_s=TIMEOUT_S) as client:
        client.reset(0)
        with pytest.raises(SafetyStop, match="outside the workspace") as refused:
            client.act(rows[0])
        assert refused.value.kind == "unsafe_target"
        np.testing.assert_array_equal(refused.value.hold_pos_m, rows[0].tcp_pos_m)
        with pytest.raises(ServerError, match="observed position .* outside the workspace") as outside:
            client.act(rows[2])  # 2 cm away: the observation itself is refused
        assert outside.value.kind == "bad_value"


def test_a_killed_server_gives_the_client_a_clear_error(tiny_checkpoint: Path) -> None:
    cmd = [
        sys.executable,
        "-m",
        "irdp_model.serve",
        "--checkpoint",
        str(tiny_checkpoint),
        "--port",
        "0",
        "--threads",
        "1",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        line = proc.stdout.readline()  # type: ignore[union-attr]
        assert line.startswith("irdp-serve: listening on tcp://127.0.0.1:"), line
        endpoint = line.split()[-1]
        client = PolicyClient(endpoint, timeout_s=TIMEOUT_S)
        client.reset(0)
        client.act(random_rows(1, seed=0)[0])
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        client.timeout_ms = 500  # from here on no reply can come
        with pytest.raises(ServerUnavailable, match=f"{endpoint}: no reply to 'act' within 0.5 s"):
            client.act(random_rows(1, seed=1)[0])
        with pytest.raises(ServerUnavailable):  # the socket was reopened: a second call fails the same way
            client.reset(0)
        client.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)


def test_serve_cli_refuses_bad_limits(tiny_checkpoint: Path, capsys) -> None:
    from irdp_model.serve import main

    assert main(["--checkpoint", str(tiny_checkpoint), "--workspace", "1,2,3"]) == 2
    assert "--workspace: expected xmin,ymin,zmin,xmax,ymax,zmax" in capsys.readouterr().err


def test_evaluation_through_the_server_equals_in_process_evaluation(
    serve, tmp_path: Path, tiny_checkpoint: Path
) -> None:
    from pipelines.evaluate import EvalConfig, evaluate

    cfg = EvalConfig(task="box_flip", trials=2, seed_base=500, camera_size=(32, 32), max_seconds=0.8, plots=False)
    local = evaluate(tiny_checkpoint, cfg, tmp_path / "local", progress=False)
    server = serve(SafetyConfig())  # the default limits: they do not bind on these trials
    served = evaluate(None, cfg, tmp_path / "served", progress=False, server=server.endpoint)
    assert served["server"] == server.endpoint and served["mode"] == local["mode"] == "closed_loop"
    drop = ("latency_ms_mean", "latency_ms_p99")
    assert [{k: v for k, v in t.items() if k not in drop} for t in served["trials"]] == [
        {k: v for k, v in t.items() if k not in drop} for t in local["trials"]
    ]
    assert server.served == sum(t["steps"] for t in local["trials"])
    # an evaluation asking for other inference settings than the server runs is refused, not run
    with pytest.raises(ConfigError, match="the server runs"):
        evaluate(
            None,
            replace(cfg, inference=InferenceConfig(exec_horizon=4)),
            tmp_path / "x",
            progress=False,
            server=server.endpoint,
        )


def test_eval_cli_takes_a_server_or_a_checkpoint(serve, tmp_path: Path, tiny_checkpoint: Path, capsys) -> None:
    from pipelines.evaluate import main

    server = serve()
    common = [
        "--task",
        "box_flip",
        "--trials",
        "1",
        "--seed-base",
        "700",
        "--max-seconds",
        "0.3",
        "--camera-size",
        "32x32",
        "--no-plots",
        "--no-progress",
    ]
    assert (
        main(["--server", server.endpoint, "--checkpoint", str(tiny_checkpoint), "--out", str(tmp_path / "a"), *common])
        == 2
    )
    assert "exactly one of --checkpoint and --server" in capsys.readouterr().err
    assert main(["--server", server.endpoint, "--out", str(tmp_path / "b"), *common]) == 0
    assert "implicitrdp on box_flip: 0/1 successes" in capsys.readouterr().out
