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

TARGET_ADDED_MS = 2.0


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
    import psutil

    out: dict[str, list] = {"local": [], "served": [], "ping": [], "refreshed": [], "local_cpu": [], "served_cpu": []}
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Path(tmp) / "ckpt"
        ckpt.mkdir()
        policy.save(ckpt)
        cmd = [
            sys.executable,
            "-m",
            "irdp_model.serve",
            "--checkpoint",
            str(ckpt),
            "--port",
            "0",
            "--threads",
            str(args.threads),
            "--force-limit",
            "0",
            "--max-step",
            "0",
            "--workspace",
            "none",  # the rows walk 2 m: no box, the transport is what is measured
        ]
        server = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            line = server.stdout.readline()  # type: ignore[union-attr]
            if "listening on" not in line:
                raise SystemExit(f"irdp-serve did not start: {line!r}")
            client = PolicyClient(line.split()[-1], timeout_s=30.0, image_format=args.image_format)
            child = psutil.Process(server.pid)

            def cpu_s() -> float:  # this process and the server's, user + system
                a, b = time.process_time(), child.cpu_times()
                return a + b.user + b.system

            local = make_runner(Policy.load(ckpt), InferenceConfig(seed=0))
            local.reset(0)
            client.reset(0)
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
            client.close()
        finally:
            server.terminate()
            server.wait(10)
    return {k: np.asarray(v) for k, v in out.items()}, hw  # type: ignore[return-value]


def _report(t: dict[str, np.ndarray]) -> bool:
    """Print the table; True when the target is met."""
    print(
        f"{'steps':<10} {'n':>4} {'in-process p50':>15} {'p99':>8} {'served p50':>11} {'p99':>8} {'added p50':>10} {'added p99':>10}"
    )
    diff_ok = False
    for name, sel in (("fast", ~t["refreshed"]), ("refresh", t["refreshed"])):
        if not sel.any():
            continue
        a, b = t["local"][sel], t["served"][sel]
        d50 = np.percentile(b, 50) - np.percentile(a, 50)
        d99 = np.percentile(b, 99) - np.percentile(a, 99)
        print(
            f"{name:<10} {sel.sum():>4} {np.percentile(a, 50):>12.2f} ms {np.percentile(a, 99):>5.2f} ms "
            f"{np.percentile(b, 50):>8.2f} ms {np.percentile(b, 99):>5.2f} ms {d50:>7.2f} ms {d99:>7.2f} ms"
        )
        if name == "fast":
            diff_ok = d99 <= TARGET_ADDED_MS
    pg = t["ping"]
    print(
        f"{'ping':<10} {len(pg):>4} {'':>15} {'':>8} {np.percentile(pg, 50):>8.2f} ms {np.percentile(pg, 99):>5.2f} ms"
        f"   (transport only: encode, round trip, decode)"
    )
    fast = ~t["refreshed"]
    cpu_local, cpu_served = t["local_cpu"][fast].mean(), t["served_cpu"][fast].mean()
    print(
        f"{'CPU mean':<10} {fast.sum():>4} {cpu_local:>12.2f} ms {'':>8} {cpu_served:>8.2f} ms {'':>8} "
        f"{cpu_served - cpu_local:>7.2f} ms   (fast steps, CPU time of client + server processes)"
    )
    load = os.getloadavg()[0]
    print(
        f"target: the transport adds <= {TARGET_ADDED_MS:g} ms to a fast step at p99 (served - in-process): "
        f"{'met' if diff_ok else 'NOT met'}"
    )
    if load > (os.cpu_count() or 1):
        print(
            f"warning: load average {load:.1f} on {os.cpu_count()} cores: wall-clock tails here are the scheduler's, "
            "not the transport's; the ping and CPU rows are the robust figures"
        )
    return diff_ok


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
    times, hw = _measure(args)
    print(
        f"preset {args.preset}, {args.steps} steps, images {hw[1]}x{hw[0]} as {args.image_format}, "
        f"{args.threads} torch thread(s) per process, server in a child process on loopback"
    )
    return 0 if _report(times) else 1


if __name__ == "__main__":
    sys.exit(main())
