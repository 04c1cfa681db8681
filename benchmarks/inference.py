"""Fast-step latency of consistent inference (paper Alg. 1) with caching vs with nothing cached.

    python benchmarks/inference.py                         # default and paper presets, 2 torch threads
    python benchmarks/inference.py --presets default --steps 200 --threads 1

Per preset (random weights: latency does not depend on the values), in one run on the same
inputs and the same chunk:
  cached      `ConsistentRunner.act` on a fast step: the GRU continued over the wrench rows that
              changed, then 8 DDIM steps that run the denoiser's incremental mode only on those
              rows (l - lag + 1: one with the defaults l = window.fast_lag_steps = 1), reusing the
              chunk's `DenoiserCache` (slow and time tokens' keys/values, the new fast tokens'
              once for all DDIM steps, the settled rows' self-attention keys/values) under
              `torch.inference_mode` (irdp_model.inference._ChunkState)
  slow-cache  the paper's Alg. 1 caching only (slow tokens, their keys/values, the noise): the
              full padded prefix is denoised at every step (`incremental=False`)
  uncached    the same step as a naive loop does it: the ResNet re-encodes the h_o images, the slow
              keys/values are recomputed at every denoiser call, then GRU + 8 full DDIM steps
  refresh     the slow-loop step of the runner (once every h_e steps): slow encoding + a fast step
Wall-clock p50 / p99 and the process-CPU p50 (robust on a shared machine) are printed, with the
ratios to the cached step (wall p50 and CPU p50). Targets: cached p99 <= 30 ms on this CPU and
>= 3x faster than uncached (wall p50), checked for every preset (the paper: < 30 ms per fast
step on an RTX 4090; the paper-size network reads ~2 GB of weights per fast step here, so its
p99 target is out of reach on this CPU: memory bandwidth, not overhead). Threads: 2 by default;
the cached step's matmuls have 1-2 rows, too small for torch to split, so the thread count
barely changes it (measured); it is the ResNet of the other steps that uses the second core.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "eval"))

TARGET_P99_MS = 30.0
TARGET_SPEEDUP = 3.0


def _policy(preset: str):
    from irdp_model.config import resolve_config
    from irdp_model.normalizer import Normalizer
    from irdp_model.policy import Policy, build_model
    from irdp_model.windows import action_dim, proprio_dim

    cfg = resolve_config(preset, None, {"train": {"device": "cpu"}})
    torch.manual_seed(0)
    w = cfg.window
    p, a = proprio_dim(w), action_dim(w)
    stats = {"proprio": (np.full(p, -0.3), np.full(p, 0.3)), "wrench": (np.full(6, -5.0), np.full(6, 5.0)),
             "action": (np.full((w.horizon, a), -0.05), np.full((w.horizon, a), 0.05))}  # per chunk row, as training fits it  # fmt: skip
    return Policy(cfg, build_model(cfg), Normalizer(stats))


def _timed(fn) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return 1000 * (time.perf_counter() - t0), 1000 * (time.process_time() - c0)


def measure(preset: str, steps: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    from tiny_policies import random_rows

    from irdp_model.inference import ConsistentRunner, InferenceConfig, chunk_wrench_rows
    from irdp_model.model import SlowContext

    policy = _policy(preset)
    h, w = policy.config.window.image_hw
    runner = ConsistentRunner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=0))
    rows = random_rows(steps + 1, seed=0, image_hw=(h, w))
    out: dict[str, list[tuple[float, float]]] = {"cached": [], "slow-cache": [], "uncached": [], "refresh": []}
    h_o, lat = runner.h_o, runner.cfg.latency_steps

    def fast_inputs() -> tuple[int, torch.Tensor]:
        length = h_o + runner.step_index - runner.chunk_start + lat
        return length, policy.encode_fast(chunk_wrench_rows(runner.wrench, runner.chunk_start, h_o, length, runner.lag))

    def slow_cache_step() -> None:
        length, fast = fast_inputs()
        policy.sample(runner.slow, fast, runner.noise[:, :length])

    def naive_step() -> None:
        slow = runner._encode_slow(runner.step_index)  # ResNet + projections, then K/V in every denoise call
        length, fast = fast_inputs()
        policy.sample(SlowContext(tokens=slow.tokens, kv=[]), fast, runner.noise[:, :length])

    with torch.no_grad():
        runner.act(rows[0])  # warm-up (allocations, first-call overheads)
        for row in rows[1:]:
            refresh = runner.step_index + 1 - runner.chunk_start >= runner.cfg.exec_horizon
            out["refresh" if refresh else "cached"].append(_timed(lambda row=row: runner.act(row)))
            if not refresh:  # the same step, the same inputs, the other two ways
                out["slow-cache"].append(_timed(slow_cache_step))
                out["uncached"].append(_timed(naive_step))
    return {k: (np.array([v[0] for v in vals]), np.array([v[1] for v in vals])) for k, vals in out.items()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--presets", default="default,paper", help="comma-separated irdp-train presets")
    p.add_argument("--steps", type=int, default=120, help="control steps per preset (default 120)")
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads (default 2)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    load = os.getloadavg()[0]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs, load average {load:.2f} at start")
    print()
    print("| preset | step | n | wall p50 [ms] | wall p99 [ms] | CPU p50 [ms] | / cached (wall p50) | / cached (CPU p50) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    verdicts = []
    for preset in args.presets.split(","):
        res = measure(preset, args.steps)
        base, base_cpu = float(np.median(res["cached"][0])), float(np.median(res["cached"][1]))
        for name in ("cached", "slow-cache", "uncached", "refresh"):
            wall, cpu = res[name]
            ratio, ratio_cpu = np.median(wall) / base, np.median(cpu) / base_cpu
            print(f"| {preset} | {name} | {len(wall)} | {np.median(wall):.1f} | {np.percentile(wall, 99):.1f} | {np.median(cpu):.1f} "
                  f"| {ratio:.2f}x | {ratio_cpu:.2f}x |")  # fmt: skip
        p99 = float(np.percentile(res["cached"][0], 99))
        speedup = float(np.median(res["uncached"][0]) / base)
        verdicts.append(f"{preset} cached p99 {p99:.1f} ms (target <= {TARGET_P99_MS:g}): {'met' if p99 <= TARGET_P99_MS else 'NOT met'}")
        verdicts.append(f"{preset} uncached / cached {speedup:.2f}x (target >= {TARGET_SPEEDUP:g}x): "
                        f"{'met' if speedup >= TARGET_SPEEDUP else 'NOT met'}")  # fmt: skip
    print()
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    for v in verdicts:
        print(v)
    return 0


if __name__ == "__main__":
    sys.exit(main())
