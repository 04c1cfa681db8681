"""Fast-step latency of consistent inference (paper Alg. 1) with caching vs with nothing cached.

    python benchmarks/inference.py                         # default and paper presets, 2 torch threads
    python benchmarks/inference.py --presets default --steps 200 --threads 1
    python benchmarks/inference.py --skip-latency --checkpoint runs/flip/last --data flip.zarr   # fast-path accuracy

Per preset (random weights: latency does not depend on the values), in one run on the same
inputs and the same chunk:
  cached      `ConsistentRunner.act` on a fast step: the GRU continued over the wrench rows that
              changed, then 8 DDIM steps that run the denoiser's incremental mode only on those
              rows (l - lag + 1: one with the defaults l = window.fast_lag_steps = 1), reusing the
              chunk's `DenoiserCache` (slow and time tokens' keys/values, the new fast tokens'
              once for all DDIM steps, the settled rows' self-attention keys/values) under
              `torch.inference_mode` (irdp_model.runners._ChunkState)
  slow-cache  the paper's Alg. 1 caching only (slow tokens, their keys/values, the noise): the
              full padded prefix is denoised at every step (`incremental=False`)
  uncached    the same step as a naive loop does it: the ResNet re-encodes the h_o images, the slow
              keys/values are recomputed at every denoiser call, then GRU + 8 full DDIM steps
  cached KIND the cached step with `InferenceConfig.fast_path=KIND` (int8 / fp16 / int4 denoiser
              weights, irdp_model/fast_path.py): its own runner fed the same rows, timed interleaved with
              the fp32 cached step (the order rotates each step), so load drifts hit both alike
  refresh     the slow-loop step of the runner (once every h_e steps): slow encoding + a fast step
  rdp fast    the RDP baseline's fast step (`RDPRunner.act` between refreshes): its tokenizer's
              causal decoder over the chunk's wrench rows, the latent cached (same preset's
              vision encoder and width; the U-Net latent diffusion of irdp_model/rdp.py)
  rdp refresh RDP's slow-loop step: slow encoding, DDIM on the latent, then a fast step
Wall-clock p50 / p99 and the process-CPU p50 (robust on a shared machine) are printed, with the
ratios to the cached step (wall p50 and CPU p50). Targets: cached p99 <= 30 ms on this CPU and
>= 3x faster than uncached (wall p50), checked for every preset (the paper: < 30 ms per fast
step on an RTX 4090; the paper-size network reads ~2 GB of weights per fast step here, so its
p99 target is out of reach on this CPU: memory bandwidth, not overhead). Fast-path target: >= 4x the fp32 cached step (wall and CPU p50) and p99 <= 30 ms.
With --kernels: the candidate 1-row kernels over the paper step's 392 linear calls.
With --checkpoint/--data: the fast paths' executed targets against fp32 (mm, rad) on the
checkpoint's held-out episodes (training's own split), every recorded row replayed through
each runner with the same seed. Threads: 2 by default;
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

from _results import markdown_table, write_section  # noqa: E402
from tiny_policies import random_rows  # noqa: E402  (it sets 1 torch thread: imported before main sets --threads)

TARGET_P99_MS = 30.0
TARGET_SPEEDUP = 3.0
TARGET_FAST_GAIN = 4.0  # the fast path >= 4x faster than the cached fp32 step, same run


def _angle_rad(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Rotation angle between unit quaternions (n, 4) xyzw (the chord form: arccos loses small angles)."""
    sign = np.where(np.sum(q1 * q2, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    return 4.0 * np.arcsin((np.linalg.norm(q1 - sign * q2, axis=-1) / 2.0).clip(0.0, 1.0))


def _int8_weight_only(lin, x, act):
    """torch's weight-only int8 op: per-output-channel symmetric weights, activations as given."""
    w = lin.weight.detach()
    scale = (w.abs().amax(1) / 127).clamp_min(1e-12)
    q = torch.round(w / scale[:, None]).clamp(-127, 127).to(torch.int8)
    x, b = x.to(act), lin.bias.detach().to(act)
    return lambda: torch.ops.aten._weight_int8pack_mm(x, q, scale.to(act)) + b


def _int4_torch(lin, x, act, group):
    """torch's CPU int4 op: groupwise asymmetric, codes in [0, 15]."""
    w = lin.weight.detach()
    n, k = w.shape
    wg = w.reshape(n, k // group, group)
    low, high = wg.amin(-1), wg.amax(-1)
    scale = ((high - low) / 15).clamp_min(1e-12)
    q = torch.round((wg - low[..., None]) / scale[..., None]).clamp(0, 15).to(torch.int32).reshape(n, k)
    packed = torch.ops.aten._convert_weight_to_int4pack_for_cpu(q, 1)
    sz = torch.stack([scale, low + 8 * scale], -1).transpose(0, 1).contiguous().to(act)  # w = (q - 8) s + zero
    x, b = x.to(act), lin.bias.detach().to(act)
    return lambda: torch.ops.aten._weight_int4pack_mm_for_cpu(x, packed, group, sz) + b


def _kernel_kinds(xs: dict[int, torch.Tensor]) -> dict:
    """Name -> (linear layer -> a call of it on one row) for every candidate 1-row kernel."""
    import torch.nn.functional as F

    from irdp_model.fast_path import INT4_GROUP, PackedWeight
    from irdp_model.int4_kernel import Int4Weight

    def packed(lin, kind):
        w = PackedWeight(lin.weight, lin.bias, kind)
        x = xs[lin.in_features]
        return lambda: F.linear(x, w, lin.bias)

    def ours(lin):
        w = Int4Weight(lin.weight, lin.bias, INT4_GROUP)
        x = xs[lin.in_features]
        return lambda: w(x)

    def bf16(lin):
        w, b, x = lin.weight.detach().bfloat16(), lin.bias.detach().bfloat16(), xs[lin.in_features].bfloat16()
        return lambda: F.linear(x, w, b)

    def fp32(lin):
        x = xs[lin.in_features]
        return lambda: F.linear(x, lin.weight, lin.bias)

    return {
        "fp32 (today's step)": fp32,
        "int8: fbgemm dynamic (weights and activation int8)": lambda lin: packed(lin, "int8"),
        "fp16: fbgemm fp16 weights": lambda lin: packed(lin, "fp16"),
        "bf16 weights and activations": bf16,
        "aten._weight_int8pack_mm, fp32 activations": lambda lin: _int8_weight_only(
            lin, xs[lin.in_features], torch.float32
        ),
        "aten._weight_int8pack_mm, bf16 activations": lambda lin: _int8_weight_only(
            lin, xs[lin.in_features], torch.bfloat16
        ),
        "aten._weight_int4pack_mm_for_cpu g32, fp32 activations": lambda lin: _int4_torch(
            lin, xs[lin.in_features], torch.float32, 32
        ),
        "aten._weight_int4pack_mm_for_cpu g32, bf16 activations": lambda lin: _int4_torch(
            lin, xs[lin.in_features], torch.bfloat16, 32
        ),
        "aten._weight_int4pack_mm_for_cpu g128, bf16 activations": lambda lin: _int4_torch(
            lin, xs[lin.in_features], torch.bfloat16, 128
        ),
        f"int4: irdp_model/int4_kernel.py g{INT4_GROUP}, int8 activations": ours,
    }


def kernels(repeats: int = 12) -> None:
    """The paper preset's linear layers as one fast step calls them (7 layers x 7 matmuls of 1 row, 8 passes,
    every weight cold in cache as in the step), wall and process CPU time per step (all torch threads):
    which 1-row kernels pay on this CPU."""
    d, layers = 768, 7
    shapes = [(d, d), (2 * d, d), (d, d), (d, d), (d, d), (4 * d, d), (d, 4 * d)]  # q, kv, out, q, out, fc1, fc2
    torch.manual_seed(0)
    lins = [[torch.nn.Linear(k, n) for n, k in shapes] for _ in range(layers)]
    kinds = _kernel_kinds({k: torch.randn(1, k) for k in (d, 4 * d)})
    print(f"{torch.get_num_threads()} torch threads")
    print(
        "| 1-row kernel, the paper step's 392 linear calls | wall per step [ms] | CPU per step [ms] | fp32 / kernel (CPU) |"
    )
    print("| --- | --- | --- | --- |")
    base = None
    with torch.inference_mode():
        for name, make in kinds.items():
            calls = [make(lin) for layer in lins for lin in layer]
            for c in calls:
                c()  # warm-up
            slow = name.endswith("fp32 activations")  # ~0.5-1 s a step: fewer repeats
            times = []
            for _ in range(3 if slow else repeats):

                def step(calls=calls) -> None:
                    for _ in range(8):  # DDIM steps
                        for c in calls:
                            c()

                times.append(_timed(step))
            wall, t = (float(np.median([v[i] for v in times])) for i in (0, 1))
            base = base or t
            print(f"| {name} | {wall:.1f} | {t:.1f} | {base / t:.2f}x |")


def accuracy(checkpoint: Path, data: Path, fast_paths: list[str], max_episodes: int) -> None:
    """Executed targets of fp32 vs each fast path, the checkpoint's held-out episodes replayed row by row."""
    from irdp_data.store import open_dataset
    from irdp_model.deploy_rows import obs_row
    from irdp_model.inference import InferenceConfig, make_runner
    from irdp_model.policy import Policy
    from irdp_model.windows import split_episodes

    policy = Policy.load(checkpoint)
    cfg, w = policy.config, policy.config.window
    ds = open_dataset(data)
    _, val = split_episodes(ds.n_episodes, w.val_fraction, cfg.train.seed)  # training's own split
    val = val[:max_episodes] if max_episodes > 0 else val
    keys = [k for k in ("camera0_rgb", "tcp_pos", "tcp_quat", w.wrench_key) if k in ds.keys]
    runners = {
        k: make_runner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=0, fast_path=k))
        for k in ["none", *fast_paths]
    }
    pos: dict[str, list[np.ndarray]] = {k: [] for k in runners}
    quat: dict[str, list[np.ndarray]] = {k: [] for k in runners}
    with torch.no_grad():
        for e in val:
            ep = ds.episode(e, keys)
            for r in runners.values():
                r.reset(e)
            for j in range(len(ep["tcp_pos"])):
                obs = obs_row({k: v[j] for k, v in ep.items()}, w.wrench_key, w.use_images)
                for k, r in runners.items():
                    t = r.act(obs)
                    pos[k].append(t.pos_m)
                    quat[k].append(t.quat_xyzw)
    ref_p, ref_q = np.array(pos["none"]), np.array(quat["none"])
    spread_q = _angle_rad(ref_q, np.repeat(ref_q[:1], len(ref_q), axis=0)).max()
    print(
        f"executed targets vs fp32: {checkpoint}, held-out episodes {val} of {data} ({len(ref_p)} control steps, every step replayed); "
        f"fp32 targets span {1000 * np.ptp(ref_p, axis=0).max():.1f} mm and {spread_q:.2e} rad"
    )
    print()
    print("| fast path | position diff p50 / p99 / max [mm] | rotation diff p50 / p99 / max [rad] |")
    print("| --- | --- | --- |")
    for k in fast_paths:
        dp = 1000 * np.linalg.norm(np.array(pos[k]) - ref_p, axis=1)
        dq = _angle_rad(np.array(quat[k]), ref_q)
        print(
            f"| {k} | {np.median(dp):.3f} / {np.percentile(dp, 99):.3f} / {dp.max():.3f} "
            f"| {np.median(dq):.2e} / {np.percentile(dq, 99):.2e} / {dq.max():.2e} |"
        )


def _policy(preset: str, variant: str | None = None):
    from irdp_model.config import resolve_config
    from irdp_model.normalizer import Normalizer
    from irdp_model.policies import policy_class
    from irdp_model.windows import action_dim, proprio_dim

    cfg = resolve_config(preset, None, {"train": {"device": "cpu"}}, variant)
    torch.manual_seed(0)
    w = cfg.window
    p, a = proprio_dim(w), action_dim(w)
    stats = {
        "proprio": (np.full(p, -0.3), np.full(p, 0.3)),
        "wrench": (np.full(6, -5.0), np.full(6, 5.0)),
        "action": (np.full((w.horizon, a), -0.05), np.full((w.horizon, a), 0.05)),
    }  # per chunk row, as training fits it
    method = policy_class(cfg.architecture)
    model = method.build_model(cfg)
    # what the method's training fits itself (RDP: the tokenizer latent's range)
    stats |= {key: (np.full(shape, -2.0), np.full(shape, 2.0)) for key, shape in method.fitted_stats(cfg).items()}
    return method(cfg, model, Normalizer(stats))


def _timed(fn) -> tuple[float, float]:
    """(wall ms, CPU ms of the whole process, every torch thread included)."""
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return 1000 * (time.perf_counter() - t0), 1000 * (time.process_time() - c0)


def measure(preset: str, steps: int, fast_paths: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    from irdp_model.inference import ConsistentRunner, InferenceConfig, chunk_wrench_rows, make_runner
    from irdp_model.model import SlowContext

    policy = _policy(preset)
    h, w = policy.config.window.image_hw
    runner = ConsistentRunner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=0))
    fast = {
        k: make_runner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=0, fast_path=k))
        for k in fast_paths
    }
    rows = random_rows(steps + 1, seed=0, image_hw=(h, w))
    out: dict[str, list[tuple[float, float]]] = {
        "cached": [],
        **{f"cached {k}": [] for k in fast_paths},
        "slow-cache": [],
        "uncached": [],
        "refresh": [],
        "rdp fast": [],
        "rdp refresh": [],
    }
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
        for r in (runner, *fast.values()):
            r.act(rows[0])  # warm-up (allocations, first-call overheads)
        for n, row in enumerate(rows[1:]):
            refresh = runner.step_index + 1 - runner.chunk_start >= runner.cfg.exec_horizon
            # fp32 and the fast paths on the same step, interleaved, in an order that rotates (the load drifts)
            order = [("cached", runner), *((f"cached {k}", r) for k, r in fast.items())]
            order = order[n % len(order) :] + order[: n % len(order)]
            for name, r in order:
                t = _timed(lambda r=r, row=row: r.act(row))
                if not refresh:
                    out[name].append(t)
                elif r is runner:
                    out["refresh"].append(t)
            if not refresh:  # the same step, the same inputs, the other two ways
                out["slow-cache"].append(_timed(slow_cache_step))
                out["uncached"].append(_timed(naive_step))
        _measure_rdp(preset, rows, out)
    return {k: (np.array([v[0] for v in vals]), np.array([v[1] for v in vals])) for k, vals in out.items()}


def _measure_rdp(preset: str, rows: list, out: dict[str, list[tuple[float, float]]]) -> None:
    """RDP's fast and refresh steps on the same observation rows."""
    from irdp_model.inference import InferenceConfig, make_runner

    rdp = make_runner(_policy(preset, "rdp"), InferenceConfig(exec_horizon=6, latency_steps=1, seed=0))
    rdp.act(rows[0])
    for row in rows[1:]:
        refresh = rdp.step_index + 1 - rdp.chunk_start >= rdp.cfg.exec_horizon
        out["rdp refresh" if refresh else "rdp fast"].append(_timed(lambda row=row: rdp.act(row)))


def _verdicts(preset: str, res: dict[str, tuple[np.ndarray, np.ndarray]], fast_paths: list[str]) -> list[str]:
    """The targets met or not, one line each."""
    base, base_cpu = float(np.median(res["cached"][0])), float(np.median(res["cached"][1]))
    p99 = float(np.percentile(res["cached"][0], 99))
    speedup = float(np.median(res["uncached"][0]) / base)
    out = [
        f"{preset} cached p99 {p99:.1f} ms (target <= {TARGET_P99_MS:g}): {'met' if p99 <= TARGET_P99_MS else 'NOT met'}",
        f"{preset} uncached / cached {speedup:.2f}x (target >= {TARGET_SPEEDUP:g}x): "
        f"{'met' if speedup >= TARGET_SPEEDUP else 'NOT met'}",
    ]
    for k in fast_paths:
        wall, cpu = res[f"cached {k}"]
        p99_k = float(np.percentile(wall, 99))
        gain, gain_cpu = base / float(np.median(wall)), base_cpu / float(np.median(cpu))
        out.append(
            f"{preset} {k}: p99 {p99_k:.1f} ms (target <= {TARGET_P99_MS:g}): {'met' if p99_k <= TARGET_P99_MS else 'NOT met'}; "
            f"fp32 cached / {k} {gain:.2f}x wall p50, {gain_cpu:.2f}x CPU p50 (target >= {TARGET_FAST_GAIN:g}x): "
            f"{'met' if min(gain, gain_cpu) >= TARGET_FAST_GAIN else 'NOT met'}"
        )
    return out


def _latency_table(presets: list[str], steps: int, fast_paths: list[str]) -> tuple[str, list[str]]:
    """(the per-preset step table, the verdicts)."""
    head = (
        "preset",
        "step",
        "n",
        "wall p50 [ms]",
        "wall p99 [ms]",
        "CPU p50 [ms]",
        "/ cached (wall p50)",
        "/ cached (CPU p50)",
    )
    rows, verdicts = [], []
    for preset in presets:
        res = measure(preset, steps, fast_paths)
        base, base_cpu = float(np.median(res["cached"][0])), float(np.median(res["cached"][1]))
        for name in res:
            wall, cpu = res[name]
            rows.append(
                (
                    preset,
                    name,
                    len(wall),
                    f"{np.median(wall):.1f}",
                    f"{np.percentile(wall, 99):.1f}",
                    f"{np.median(cpu):.1f}",
                    f"{np.median(wall) / base:.2f}x",
                    f"{np.median(cpu) / base_cpu:.2f}x",
                )
            )
        verdicts += _verdicts(preset, res, fast_paths)
    return markdown_table(head, rows), verdicts


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--presets", default="default,paper", help="comma-separated irdp-train presets")
    p.add_argument("--steps", type=int, default=120, help="control steps per preset (default 120)")
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads (default 2)")
    p.add_argument(
        "--fast-paths",
        default="int8,fp16,int4",
        help="InferenceConfig.fast_path kinds timed beside fp32 (default int8,fp16,int4; '' for none)",
    )
    p.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="trained checkpoint folder: also print the fast paths' executed-target difference against fp32 "
        "on its held-out episodes (needs --data); read only",
    )
    p.add_argument(
        "--data", type=Path, default=None, help="the checkpoint's training dataset (Zarr, read only) for --checkpoint"
    )
    p.add_argument(
        "--episodes", type=int, default=0, help="held-out episodes replayed for --checkpoint (default 0: all)"
    )
    p.add_argument(
        "--skip-latency", action="store_true", help="skip the per-preset step table (e.g. only the accuracy table)"
    )
    p.add_argument(
        "--kernels",
        action="store_true",
        help="also time the candidate 1-row linear kernels (fp32, fbgemm int8/fp16, bf16, torch's int8/int4 "
        "weight-only ops, the int4 kernel) over the paper step's weights",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    p = _parser()
    args = p.parse_args(argv)
    fast_paths = [k for k in args.fast_paths.split(",") if k]
    torch.set_num_threads(args.threads)
    load = os.getloadavg()[0]
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs, load average {load:.2f} at start"
    )
    print()
    if args.kernels:
        kernels()
        print()
    if args.checkpoint is not None:
        if args.data is None:
            p.error("--checkpoint needs --data (the held-out episodes)")
        accuracy(args.checkpoint, args.data, fast_paths, args.episodes)
        print()
    if args.skip_latency:
        return 0
    table, verdicts = _latency_table(args.presets.split(","), args.steps, fast_paths)
    body = f"torch {torch.__version__}, {torch.get_num_threads()} threads (`--threads`).\n\n{table}\n\n" + "".join(
        f"- {v}\n" for v in verdicts
    )
    print(body)
    print(f"load average {os.getloadavg()[0]:.2f} at the end")
    write_section("inference", body, load_before=load)
    return 0


if __name__ == "__main__":
    sys.exit(main())
