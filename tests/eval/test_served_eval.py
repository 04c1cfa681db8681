"""irdp-eval --server against a real irdp-serve process that is killed mid-run."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("zmq")


def _start_server(checkpoint: Path) -> tuple[subprocess.Popen, str]:
    cmd = [sys.executable, "-m", "irdp_model.serve", "--checkpoint", str(checkpoint), "--port", "0", "--threads", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    line = proc.stdout.readline()  # type: ignore[union-attr]
    assert line.startswith("irdp-serve: listening on tcp://127.0.0.1:"), line
    return proc, line.split()[-1]


def test_a_server_killed_mid_run_leaves_the_served_trials(tmp_path: Path, tiny_checkpoint: Path, capsys) -> None:
    from pipelines.evaluate import main

    proc, endpoint = _start_server(tiny_checkpoint)
    out = tmp_path / "served"
    out.mkdir()
    (out / "results.json").write_text("{}")  # an earlier run's summary in the same folder
    killed_at: list[float] = []

    def kill_after_two_trials() -> None:
        path = out / "trials.jsonl"
        while not (path.is_file() and len(path.read_text().splitlines()) >= 2):
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
        killed_at.append(time.perf_counter())

    killer = threading.Thread(target=kill_after_two_trials, daemon=True)
    killer.start()
    try:
        argv = ["--server", endpoint, "--task", "box_flip", "--trials", "30", "--seed-base", "700"]
        argv += ["--max-seconds", "0.5", "--camera-size", "32x32", "--no-plots", "--no-progress"]
        rc = main([*argv, "--server-timeout-s", "2", "--out", str(out)])
        noticed = time.perf_counter()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10)
    killer.join(5)
    err = capsys.readouterr().err
    rows = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    n = len(rows)
    assert rc == 2 and n >= 2 and [r["seed"] for r in rows] == list(range(700, 700 + n))
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert f"trial {n} (seed {700 + n}) stopped" in err
    assert re.search(r"no reply to '(act|reset)' within 2 s", err)  # killed between two requests or during one
    assert f"{n} finished trial(s) in {out / 'trials.jsonl'}" in err
    assert noticed - killed_at[0] < 2.0 + 1.5  # the configured timeout, not a fixed 30 s
    assert not (out / "results.json").exists()  # no summary: neither this unfinished run's nor the earlier one's
