"""tests/eval: a saved tiny checkpoint and servers of it; helpers live in tiny_policies.py (imported by path, like tests/model)."""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from tiny_policies import tiny_policy  # noqa: E402


@pytest.fixture()
def tiny_checkpoint(tmp_path: Path) -> Path:
    """A saved SSL checkpoint folder (config.json, normalizer.json, model.safetensors)."""
    path = tmp_path / "ckpt"
    path.mkdir()
    tiny_policy("implicitrdp").save(path)
    return path


@pytest.fixture()
def serve(tiny_checkpoint: Path) -> Iterator:
    """A function starting a PolicyServer of the tiny checkpoint on a free loopback port in a
    thread (its safety limits: `safety`, default no force or step limit); stopped at the end."""
    from irdp_model.inference import InferenceConfig
    from irdp_model.serve import PolicyServer, SafetyConfig

    servers: list[tuple[PolicyServer, threading.Thread]] = []

    def start(safety: SafetyConfig | None = None) -> PolicyServer:
        safety = safety or SafetyConfig(force_limit_n=None, max_step_m=None)
        server = PolicyServer.from_checkpoint(str(tiny_checkpoint), InferenceConfig(seed=0), safety)
        thread = threading.Thread(target=server.serve, kwargs={"port": 0, "announce": False}, daemon=True)
        thread.start()
        assert server.ready.wait(10)
        servers.append((server, thread))
        return server

    yield start
    for server, thread in servers:
        server.stop()
        thread.join(5)
