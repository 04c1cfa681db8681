"""Ingest speed and memory against the floor, on long recordings (not a test).

  python benchmarks/ingest.py                       # 1-minute and 5-minute recordings, cached under /tmp
  python benchmarks/ingest.py --minutes 1 --repeat 5 --baseline /tmp/irdp-main
  python benchmarks/ingest.py --minutes 1 3 --cache /tmp/irdp-bench-ingest --per-message

Recordings: 30 Hz 640x480 JPEG camera (camera-like detail), 1 kHz wrench, 500 Hz pose, written
with RecordingWriter as bare MCAP. For each one, `--repeat` rounds, each round running in turn:
  floor       read every message of the file (the project's reader) and decode, at full size and
              on one thread, exactly the JPEG frames the 10 Hz grid needs; nothing else (in this
              process, which has its imports done);
  floor2      the same with the decodes on two threads (what both cores can give);
  base 320    with --baseline SRC: `python -m irdp_data.cli ingest REC --image-size 320x240` of
              the source tree SRC (e.g. `git worktree add /tmp/irdp-main main`), the same way;
  ingest 320  `irdp-data ingest REC --image-size 320x240` of this tree as a subprocess (wall,
              CPU = user + sys of the process and its threads, peak RSS); the JPEGs decoded at
              1/2 size by libjpeg (the default for a new dataset);
  full dec 320  ingest 320 with --no-jpeg-scaled-decode (every JPEG decoded in full, then area-
              resized: the default before, other pixels, see docs/ingest.md);
  base full / full   the same at the recorded size (what the floor decodes);
  per msg     with --per-message: ingest 320 with the bulk parsing off (IRDP_BULK_PARSE=0).
Interleaving the variants round by round spreads other jobs' load evenly over them; the tables
give the median of the rounds. CPU seconds depend much less on other jobs than wall seconds, so
both are printed, with the load average (1 min) before and after each recording.

Targets, judged on the medians and printed as met / not met: 320x240 ingest >= 40x real time
(wall); full-size ingest <= 1.3x the floor (wall); peak RSS of the longest recording within
1.2x of the shortest. Wall-time targets are only judgeable on an otherwise idle machine: with a
load average above 1 the verdict says the load it was taken at.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from irdp_data.images import encode_image
from irdp_data.readers import open_recording
from irdp_data.writers import RecordingWriter

T0_NS = 1_700_000_000_000_000_000
CAMERA_HZ, WRENCH_HZ, POSE_HZ, GRID_HZ = 30, 1000, 500, 10
N_DISTINCT_FRAMES = 120  # encoded once, reused in turn (decoding cost is per frame anyway)


def _frames(rng: np.random.Generator) -> list[bytes]:
    """JPEGs with camera-like detail: smooth shapes plus sensor-like noise, shifted per frame."""
    base = cv2.GaussianBlur(rng.integers(0, 255, (480 + 64, 640 + 64, 3), dtype=np.uint8), (0, 0), 6)
    base = cv2.normalize(base, None, 0, 255, cv2.NORM_MINMAX)
    out = []
    for k in range(N_DISTINCT_FRAMES):
        dy, dx = k % 64, (3 * k) % 64
        img = base[dy : dy + 480, dx : dx + 640].astype(np.int16) + rng.normal(0, 6, (480, 640, 3)).astype(np.int16)
        out.append(encode_image(np.clip(img, 0, 255).astype(np.uint8), "jpeg", 90))
    return out


def make_recording(path: Path, minutes: float) -> dict:
    """Write the recording (cached: rebuilt only when missing); returns its description."""
    meta_path = path.with_suffix(".json")
    if path.exists() and meta_path.exists():
        return json.loads(meta_path.read_text())
    rng = np.random.default_rng(0)
    jpegs = _frames(rng)
    duration_ns = int(minutes * 60e9)
    cam = T0_NS + np.arange(0, duration_ns + 1, round(1e9 / CAMERA_HZ), dtype=np.int64)
    wrench = T0_NS + np.arange(0, duration_ns + 1, round(1e9 / WRENCH_HZ), dtype=np.int64)
    pose = T0_NS + np.arange(0, duration_ns + 1, round(1e9 / POSE_HZ), dtype=np.int64)
    t_w = (wrench - T0_NS) * 1e-9
    w6 = np.stack([np.sin(t_w), np.cos(t_w), 3 + np.sin(2 * t_w), 0.1 * t_w * 0, 0.2 * np.cos(t_w), -0.05 + 0 * t_w], 1)
    t_p = (pose - T0_NS) * 1e-9
    pos = np.stack([0.4 + 0.05 * np.sin(t_p), 0.01 * t_p, 0.2 + 0 * t_p], 1)
    half = np.stack([np.sin(0.1 * t_p) * 0, np.sin(0.05 * t_p), np.zeros_like(t_p), np.cos(0.05 * t_p)], 1)
    # Merge the three streams in log order (logged 1-15 ms after their stamps).
    events = sorted(
        [(int(t) + 15_000_000, 0, i) for i, t in enumerate(cam)]
        + [(int(t) + 1_000_000, 1, i) for i, t in enumerate(wrench)]
        + [(int(t) + 2_000_000, 2, i) for i, t in enumerate(pose)]
    )
    print(f"writing {path} ({minutes:g} min, {len(events)} messages) ...", flush=True)
    with RecordingWriter(path, "mcap", overwrite=True) as w:
        for log_t, kind, i in events:
            if kind == 0:
                w.write_compressed_image(
                    "/camera/color/image_raw/compressed", int(cam[i]), log_t, jpegs[i % len(jpegs)]
                )
            elif kind == 1:
                w.write_wrench("/ft_sensor/wrench", int(wrench[i]), log_t, w6[i])
            else:
                w.write_pose("/tcp_pose", int(pose[i]), log_t, pos[i], half[i])
    # The frames the grid needs: the newest at or before each grid instant (all streams start at T0).
    grid = T0_NS + np.arange(0, duration_ns + 1, round(1e9 / GRID_HZ), dtype=np.int64)
    needed = sorted(set((np.searchsorted(cam, grid, side="right") - 1).tolist()))
    meta = {"minutes": minutes, "duration_s": duration_ns * 1e-9, "bytes": path.stat().st_size, "needed_frames": needed}
    meta_path.write_text(json.dumps(meta))
    return meta


def floor_seconds(path: Path, needed: list[int], threads: int) -> tuple[float, float]:
    """Read every message; decode exactly the needed frames at full size on `threads` threads.
    Returns (wall seconds, CPU seconds of this process)."""
    needed_set = set(needed)
    t0, cpu0 = time.perf_counter(), time.process_time()
    pool = ThreadPoolExecutor(threads) if threads > 1 else None
    pending = []
    with open_recording(path) as rec:
        k = 0
        for raw in rec.messages([t.name for t in rec.topics]):
            if raw.topic.endswith("compressed"):
                if k in needed_set:
                    buf = np.frombuffer(raw.msg.data, np.uint8)
                    if pool is None:
                        cv2.imdecode(buf, cv2.IMREAD_COLOR)
                    else:
                        pending.append(pool.submit(cv2.imdecode, buf, cv2.IMREAD_COLOR))
                        if len(pending) > 16:
                            pending.pop(0).result()
                k += 1
    for fut in pending:
        fut.result()
    if pool is not None:
        pool.shutdown()
    return time.perf_counter() - t0, time.process_time() - cpu0


REPO = Path(__file__).resolve().parents[1]


def ingest_run(
    path: Path,
    workdir: Path,
    image_size: str | None = "320x240",
    bulk: bool = True,
    src: Path = REPO,
    flags: tuple[str, ...] = (),
) -> tuple[float, float, float]:
    """(wall seconds, peak RSS MiB, CPU seconds) of `irdp-data ingest [--image-size ...]` of the
    source tree `src` as a subprocess."""
    out = workdir / f"{path.stem}.zarr"
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "irdp_data.cli", "ingest", str(path), "--out", str(out), "--no-progress"]
    if image_size is not None:
        cmd += ["--image-size", image_size]
    cmd += flags
    env = {**os.environ, "IRDP_BULK_PARSE": "1" if bulk else "0", "PYTHONPATH": str(src)}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, env=env, cwd=src)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"ingest failed ({proc.returncode}): {' '.join(cmd)}")
    shutil.rmtree(out, ignore_errors=True)
    return wall, usage.ru_maxrss / 1024.0, usage.ru_utime + usage.ru_stime  # Linux reports KiB


def bench_recording(rec: Path, meta: dict, args: argparse.Namespace) -> dict:
    """Every variant `args.repeat` times, interleaved round by round; name -> list of
    (wall s, peak RSS MiB, CPU s)."""
    variants: list[tuple[str, dict]] = [("ingest 320", {})]
    if args.baseline is not None:
        variants.insert(0, ("base 320", {"src": args.baseline}))
    variants.append(("full dec 320", {"flags": ("--no-jpeg-scaled-decode",)}))
    if args.per_message:
        variants.append(("per msg", {"bulk": False}))
    variants.append(("full", {"image_size": None}))
    if args.baseline is not None:
        variants.insert(-1, ("base full", {"src": args.baseline, "image_size": None}))
    runs: dict[str, list[tuple[float, float, float]]] = {"floor": [], "floor2": []}
    runs.update({name: [] for name, _ in variants})
    with tempfile.TemporaryDirectory(dir=args.cache) as work:
        floor_seconds(rec, meta["needed_frames"][:50], 1)  # warm the page cache
        for _ in range(args.repeat):
            wall, cpu = floor_seconds(rec, meta["needed_frames"], 1)
            runs["floor"].append((wall, 0.0, cpu))
            wall, cpu = floor_seconds(rec, meta["needed_frames"], 2)
            runs["floor2"].append((wall, 0.0, cpu))
            for name, kw in variants:
                runs[name].append(ingest_run(rec, Path(work), **kw))
    return runs


def _median(runs: list[tuple[float, float, float]], i: int) -> float:
    return statistics.median(r[i] for r in runs)


def _verdict(ok: bool, load: float, wall_target: bool = True) -> str:
    text = "met" if ok else "not met"
    if wall_target and load > 1.0:
        text += f" (load average {load:.1f} on {os.cpu_count()} cores: wall times measure the other jobs too)"
    return text


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, nargs="+", default=[1.0, 5.0], help="recording lengths (default 1 5)")
    p.add_argument("--cache", type=Path, default=Path("/tmp/irdp-bench-ingest"), help="where the recordings are kept")
    p.add_argument("--repeat", type=int, default=3, help="rounds of every variant, interleaved (default 3)")
    p.add_argument(
        "--baseline",
        type=Path,
        metavar="SRC",
        help="a source tree of the code to compare with (its irdp_data is run the same way), e.g. a "
        "`git worktree` of main (default: none)",
    )
    p.add_argument("--per-message", action="store_true", help="also run with the bulk parsing off (IRDP_BULK_PARSE=0)")
    args = p.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    if args.baseline is not None:
        args.baseline = args.baseline.resolve()
    results = []
    for minutes in args.minutes:
        rec = args.cache / f"long_{minutes:g}min.mcap"
        meta = make_recording(rec, minutes)
        load_before = os.getloadavg()[0]
        runs = bench_recording(rec, meta, args)
        results.append((minutes, meta, runs, load_before, os.getloadavg()[0]))
    _print_tables(results, args)
    return 0


def _print_tables(results: list, args: argparse.Namespace) -> None:
    print(f"\ningest benchmark, {os.cpu_count()} cores, median of {args.repeat} interleaved rounds")
    names = [n for n in results[0][2] if n not in ("floor", "floor2")]
    print(
        "| recording | size | grid frames | load avg (before, after) | floor 1 thread [s] | floor 2 threads [s] | "
        + " | ".join(f"{n} [s] / CPU [s]" for n in names)
        + " | 320 real time | full / floor |"
    )
    print("| --- " * (8 + len(names)) + "|")
    for minutes, meta, runs, load0, load1 in results:
        dur = meta["duration_s"]
        cells = " | ".join(f"{_median(runs[n], 0):.2f} / {_median(runs[n], 2):.2f}" for n in names)
        print(
            f"| {minutes:g} min | {meta['bytes'] / 2**20:.0f} MiB | {len(meta['needed_frames'])} | {load0:.1f}, {load1:.1f} | "
            f"{_median(runs['floor'], 0):.2f} (CPU {_median(runs['floor'], 2):.2f}) | {_median(runs['floor2'], 0):.2f} | "
            f"{cells} | {dur / _median(runs['ingest 320'], 0):.1f}x | "
            f"{_median(runs['full'], 0) / _median(runs['floor'], 0):.2f}x |"
        )
    if args.baseline is not None:
        print(f"\nthis tree against the baseline {args.baseline} (median CPU s, median wall s):")
        for minutes, _, runs, _, _ in results:
            # the second line: the same pixels as the baseline's default (every JPEG decoded in full)
            for size, base_key, new_key in (
                ("320", "base 320", "ingest 320"),
                ("320 full dec", "base 320", "full dec 320"),
                ("full", "base full", "full"),
            ):
                base, new = runs[base_key], runs[new_key]
                print(
                    f"  {minutes:g} min {size:>12}: CPU {_median(base, 2):.2f} -> {_median(new, 2):.2f} s "
                    f"({_median(new, 2) / _median(base, 2) - 1:+.0%}), wall {_median(base, 0):.2f} -> "
                    f"{_median(new, 0):.2f} s ({_median(new, 0) / _median(base, 0) - 1:+.0%})"
                )
    load = max(max(r[3], r[4]) for r in results)
    slowest = min(r[1]["duration_s"] / _median(r[2]["ingest 320"], 0) for r in results)
    worst = max(_median(r[2]["full"], 0) / _median(r[2]["floor"], 0) for r in results)
    worst_cpu = max(_median(r[2]["full"], 2) / _median(r[2]["floor"], 2) for r in results)
    print("\ntargets:")
    print(f"  320x240 ingest >= 40x real time: slowest {slowest:.1f}x: {_verdict(slowest >= 40, load)}")
    unscaled = min(r[1]["duration_s"] / _median(r[2]["full dec 320"], 0) for r in results)
    print(f"    (--no-jpeg-scaled-decode: slowest {unscaled:.1f}x: {_verdict(unscaled >= 40, load)})")
    print(
        f"  full-size ingest <= 1.3x the floor: worst {worst:.2f}x (CPU {worst_cpu:.2f}x): "
        f"{_verdict(worst <= 1.3, load)}"
    )
    if len(results) > 1:
        rss = _median(results[-1][2]["ingest 320"], 1) / _median(results[0][2]["ingest 320"], 1)
        print(
            f"  peak RSS (320x240) {results[-1][0]:g} min / {results[0][0]:g} min <= 1.2x: {rss:.2f}x: "
            f"{_verdict(rss <= 1.2, load, wall_target=False)}"
        )


if __name__ == "__main__":
    sys.exit(main())
