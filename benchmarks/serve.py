"""What the policy server's transport adds to a control step: served vs in-process, in one run.

    python benchmarks/serve.py                     # default preset, 200 steps, 1 torch thread each
    python benchmarks/serve.py --steps 400 --image-format jpeg

A random-weight policy of the preset (latency does not depend on the values) is saved to a
temporary checkpoint; `irdp-serve` runs it in a child process on 127.0.0.1 (an OS-chosen port),
and this process runs the same checkpoint in-process. The same observation rows go through both,
interleaved step by step (in-process step k, then served step k) so that load from other
processes on this shared machine hits both alike. Timed:
  in-process   `runner.act(row)` (wall clock)
  served       `PolicyClient.act(row)`: encode (PNG image, raw-byte arrays, msgpack), ZeroMQ
               round trip on loopback, decode, the server's runner.act, the safety limits, reply
  CPU          process CPU time of both processes during each step (psutil for the server;
               its 10 ms clock ticks average out in the mean): what the transport costs in
               work, not in waiting for a core
  ping         `PolicyClient.ping(row)`: the same encode, round trip and decode without the
               policy step: the transport's own cost, free of the difference in when each
               process gets a core (which dominates "served - in-process" on a loaded machine)
Fast steps (those that do not refresh the slow loop) and refresh steps are reported apart.
Target: the transport adds <= 2 ms at p99: served p99 - in-process p99 on fast steps. On a
loaded machine (load average above the core count, which the run reports) wall-clock tails
are set by the scheduler; the ping and the CPU rows then say what the transport itself costs.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "eval"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import markdown_table, write_section  # noqa: E402

TARGET_ADDED_MS = 2.0


def _start_server(ckpt: Path, threads: int) -> tuple[subprocess.Popen, str]:
    """`irdp-serve` of the checkpoint in a child process, safety limits off; returns it and its endpoint."""
    cmd = [sys.executable, "-m", "irdp_model.serve", "--checkpoint", str(ckpt), "--port", "0"]
    cmd += ["--threads", str(threads), "--force-limit", "0", "--max-step", "0"]
    cmd += ["--workspace", "none"]  # the rows walk 2 m: no box, the transport is what is measured
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    line = server.stdout.readline()  # type: ignore[union-attr]
    if "listening on" not in line:
        server.terminate()
        raise SystemExit(f"irdp-serve did not start: {line!r}")
    return server, line.split()[-1]


def _time_steps(local, client, server_pid: int, rows: list) -> dict[str, list]:
    """Ping, in-process step and served step of every row in turn: wall [ms] and CPU of both processes [ms]."""
    import psutil

    child = psutil.Process(server_pid)

    def cpu_s() -> float:  # this process and the server's, user + system
        a, b = time.process_time(), child.cpu_times()
        return a + b.user + b.system

    out: dict[str, list] = {"local": [], "served": [], "ping": [], "refreshed": [], "local_cpu": [], "served_cpu": []}
    for row in rows:
        t0 = time.perf_counter()
        client.ping(row)
        c1, t1 = cpu_s(), time.perf_counter()
        mine = local.act(row)
        c2, t2 = cpu_s(), time.perf_counter()
        theirs = client.act(row)
        c3, t3 = cpu_s(), time.perf_counter()
        out["local_cpu"].append(1e3 * (c2 - c1))
        out["served_cpu"].append(1e3 * (c3 - c2))
        if not np.array_equal(mine.pos_m, theirs.pos_m):
            raise SystemExit("served target differs from the in-process one")
        for key, value in (("ping", t1 - t0), ("local", t2 - t1), ("served", t3 - t2)):
            out[key].append(1e3 * value)
        out["refreshed"].append(mine.refreshed)
    return out


def _measure(args: argparse.Namespace) -> tuple[dict[str, np.ndarray], tuple[int, int]]:
    """Per step: in-process and served wall times [ms], the ping [ms], whether the step refreshed."""
    from inference import _policy  # benchmarks/inference.py's random policy of a preset
    from tiny_policies import random_rows

    from irdp_model.client import PolicyClient
    from irdp_model.inference import InferenceConfig, make_runner
    from irdp_model.policy import Policy

    policy = _policy(args.preset)
    hw = tuple(policy.config.window.image_hw)
    rows = random_rows(args.steps, seed=0, image_hw=hw)  # type: ignore[arg-type]
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Path(tmp) / "ckpt"
        ckpt.mkdir()
        policy.save(ckpt)
        server, endpoint = _start_server(ckpt, args.threads)
        try:
            client = PolicyClient(endpoint, timeout_s=30.0, image_format=args.image_format)
            local = make_runner(Policy.load(ckpt), InferenceConfig(seed=0))
            local.reset(0)
            client.reset(0)
            out = _time_steps(local, client, server.pid, rows)
            client.close()
        finally:
            server.terminate()
            server.wait(10)
    return {k: np.asarray(v) for k, v in out.items()}, hw  # type: ignore[return-value]


def _report(t: dict[str, np.ndarray]) -> tuple[str, bool]:
    """The table as markdown, and whether the target is met."""
    rows, diff_ok = [], False
    for name, sel in (("fast", ~t["refreshed"]), ("refresh", t["refreshed"])):
        if not sel.any():
            continue
        a, b = np.percentile(t["local"][sel], (50, 99)), np.percentile(t["served"][sel], (50, 99))
        rows.append([name, sel.sum(), *(f"{v:.2f} ms" for v in (*a, *b, *(b - a)))])
        if name == "fast":
            diff_ok = b[1] - a[1] <= TARGET_ADDED_MS
    ping = np.percentile(t["ping"], (50, 99))
    rows.append(["ping (transport only)", len(t["ping"]), "", "", *(f"{v:.2f} ms" for v in ping), "", ""])
    fast = ~t["refreshed"]
    cpu_local, cpu_served = t["local_cpu"][fast].mean(), t["served_cpu"][fast].mean()
    cpu = (f"{cpu_local:.2f} ms", "", f"{cpu_served:.2f} ms", "", f"{cpu_served - cpu_local:.2f} ms", "")
    rows.append(["CPU mean, fast steps", fast.sum(), *cpu])
    header = ["steps", "n", "in-process p50", "p99", "served p50", "p99", "added p50", "added p99"]
    text = (
        f"{markdown_table(header, rows)}\n\nTarget: the transport adds <= {TARGET_ADDED_MS:g} ms to a fast step at "
        f"p99 (served - in-process): {'met' if diff_ok else 'NOT met'}."
    )
    load = os.getloadavg()[0]
    if load > (os.cpu_count() or 1):
        text += (
            f" Load average {load:.1f} on {os.cpu_count()} cores: wall-clock tails here are the scheduler's, "
            "not the transport's; the ping and CPU rows are the robust figures."
        )
    return text, diff_ok


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="default", help="irdp-train preset of the random policy (default: default)")
    p.add_argument("--steps", type=int, default=200, help="control steps timed on each path (default 200)")
    p.add_argument("--threads", type=int, default=1, help="torch threads in each process (default 1)")
    p.add_argument(
        "--image-format", choices=("png", "jpeg"), default="png", help="how the client sends images (default png)"
    )
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()[0]
    times, hw = _measure(args)
    table, ok = _report(times)
    body = (
        f"Preset {args.preset}, {args.steps} steps, images {hw[1]}x{hw[0]} as {args.image_format}, "
        f"{args.threads} torch thread(s) per process, server in a child process on loopback; in-process and "
        f"served steps interleaved:\n\n{table}"
    )
    print(body)
    write_section("serve", body, load_before=load_before)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
