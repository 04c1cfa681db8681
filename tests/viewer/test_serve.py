"""`irdp-data viz DATASET --serve`: the web viewer and its gRPC port listen on 127.0.0.1 only."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _listening(proc: psutil.Process) -> list[tuple[str, int]]:
    found = []
    for p in [proc, *proc.children(recursive=True)]:
        try:
            found += [
                (c.laddr.ip, c.laddr.port) for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN
            ]
        except psutil.NoSuchProcess:
            continue
    return found


def _viz_serve_cmd(dataset: Path, grpc_port: int, web_port: int) -> list[str]:
    """`irdp-data viz DATASET --serve` through the real dispatcher, in a process of its own."""
    code = "import sys; from irdp_data.cli_runner import run_cli; sys.exit(run_cli('irdp-data', '', {'viz': 'viewer.cli'}, sys.argv[1:]))"
    return [
        sys.executable,
        "-c",
        code,
        "viz",
        str(dataset),
        "--serve",
        "--port",
        str(grpc_port),
        "--web-port",
        str(web_port),
    ]


def test_serve_binds_loopback_only_and_stops_cleanly(helix_dataset: tuple[Path, list]) -> None:
    grpc_port, web_port = _free_port(), _free_port()
    cmd = _viz_serve_cmd(helix_dataset[0], grpc_port, web_port)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    ps = psutil.Process(proc.pid)
    try:
        deadline = time.monotonic() + 60
        listening: list[tuple[str, int]] = []
        while time.monotonic() < deadline and {grpc_port, web_port} - {port for _, port in listening}:
            assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else ""
            time.sleep(0.3)
            listening = _listening(ps)
        assert {grpc_port, web_port} <= {port for _, port in listening}, listening
        assert {ip for ip, _ in listening} == {"127.0.0.1"}
        children = ps.children(recursive=True)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        gone, alive = psutil.wait_procs(children, timeout=10)
        assert alive == []  # the rerun server did not outlive the command
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    output = proc.stdout.read().decode() if proc.stdout else ""
    assert f"http://127.0.0.1:{web_port}/" in output


def test_a_killed_command_leaves_no_server_behind(helix_dataset: tuple[Path, list]) -> None:
    grpc_port, web_port = _free_port(), _free_port()
    cmd = _viz_serve_cmd(helix_dataset[0], grpc_port, web_port)
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ps = psutil.Process(proc.pid)
    children: list[psutil.Process] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not children:
            time.sleep(0.2)
            children = ps.children(recursive=True)
        assert children, "the rerun server never started"
        proc.kill()  # SIGKILL: no handler runs in the command
        proc.wait(timeout=10)
        gone, alive = psutil.wait_procs(children, timeout=10)
        assert alive == []
    finally:
        for child in children:  # never leave a server running, even when the test fails
            if child.is_running():
                child.kill()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
