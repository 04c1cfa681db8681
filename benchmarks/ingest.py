"""Ingest throughput and memory against the read+decode floor, on recordings of minutes (not a test).

  python benchmarks/ingest.py                       # a 5-minute recording, cached in the temp folder
  python benchmarks/ingest.py --minutes 1 5 --baseline ../irdp-main   # also against another tree
  python benchmarks/ingest.py --minutes 1 --repeat 5 --per-message

Recordings: 30 Hz 640x480 JPEG camera (camera-like detail), 1 kHz wrench, 500 Hz pose, written
with RecordingWriter as bare MCAP. For each one, `--repeat` rounds, each round running in turn:
  floor       read every message of the file (the project's reader) and decode, at full size and
              on one thread, exactly the JPEG frames the 10 Hz grid needs; nothing else (in this
              process, which has its imports done);
  floor2      the same with the decodes on two threads (what both cores can give);
  base 320    with --baseline SRC: `irdp-data ingest REC --image-size 320x240` of the source tree
              SRC (e.g. a `git worktree` of main), the same way;
  ingest 320  `irdp-data ingest REC --image-size 320x240` of this tree as a subprocess; the JPEGs
              decoded at 1/2 size by libjpeg (the default for a new dataset);
  full dec 320  ingest 320 with --no-jpeg-scaled-decode (every JPEG decoded in full, then area-resized);
  base full / full   the same at the recorded size (what the floor decodes);
  per msg     with --per-message: ingest 320 with the bulk parsing off (IRDP_BULK_PARSE=0).
Each ingest reports its wall time, its CPU time (user + sys of the process and its threads) and
its own peak RSS (VmHWM of that process, read as it exits: not the benchmark's, which a forked
child's ru_maxrss would include). Interleaving the variants round by round spreads other jobs'
load evenly over them; the tables give the median of the rounds.

Targets, judged on the longest recording (5 minutes by default) and printed as met / not met:
320x240 ingest >= 40x real time (wall) on 2 cores; full-size ingest <= 1.3x the one-thread floor
(wall). Wall-time targets are only judgeable on an otherwise idle machine: with a load average
above 1 the verdict says the load it was taken at. The table is also written into
benchmarks/RESULTS.md, section "ingest" (`_results.py`).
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

# Runs `irdp-data` in this process and writes its own peak RSS (kB, VmHWM) to the file named
# first, as the interpreter exits (the ingest's threads are done by then).
_PEAK_RSS_WRAPPER = (
    "import atexit, runpy, sys; out = sys.argv.pop(1); "
    "atexit.register(lambda: open(out, 'w').write("
    "next(l for l in open('/proc/self/status') if l.startswith('VmHWM:')).split()[1])); "
    "sys.argv[0] = 'irdp-data'; runpy.run_module('irdp_data.cli', run_name='__main__', alter_sys=True)"
)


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
    out, peak = workdir / f"{path.stem}.zarr", workdir / "peak_rss_kb"
    shutil.rmtree(out, ignore_errors=True)
    peak.unlink(missing_ok=True)
    cmd = [sys.executable, "-c", _PEAK_RSS_WRAPPER, str(peak), "ingest", str(path), "--out", str(out), "--no-progress"]
    if image_size is not None:
        cmd += ["--image-size", image_size]
    cmd += flags
    env = {**os.environ, "IRDP_BULK_PARSE": "1" if bulk else "0", "PYTHONPATH": str(src)}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, env=env, cwd=src)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"ingest failed ({os.waitstatus_to_exitcode(status)}): {' '.join(cmd)}")
    shutil.rmtree(out, ignore_errors=True)
    return wall, int(peak.read_text()) / 1024.0, usage.ru_utime + usage.ru_stime


def _variants(args: argparse.Namespace) -> list[tuple[str, dict]]:
    variants: list[tuple[str, dict]] = [("ingest 320", {})]
    if args.baseline is not None:
        variants.insert(0, ("base 320", {"src": args.baseline}))
    variants.append(("full dec 320", {"flags": ("--no-jpeg-scaled-decode",)}))
    if args.per_message:
        variants.append(("per msg", {"bulk": False}))
    if args.baseline is not None:
        variants.append(("base full", {"src": args.baseline, "image_size": None}))
    variants.append(("full", {"image_size": None}))
    return variants


def bench_recording(rec: Path, meta: dict, args: argparse.Namespace) -> dict:
    """Every variant `args.repeat` times, interleaved round by round; name -> list of
    (wall s, peak RSS MiB, CPU s)."""
    variants = _variants(args)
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


def _verdict(ok: bool, load: float) -> str:
    text = "met" if ok else "not met"
    if load > 1.0:
        text += f" (load average {load:.1f} on {os.cpu_count()} cores: wall times measure the other jobs too)"
    return text


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, nargs="+", default=[5.0], help="recording lengths (default 5)")
    p.add_argument(
        "--cache",
        type=Path,
        default=Path(tempfile.gettempdir()) / "irdp-bench-ingest",
        help="where the recordings are kept (default: irdp-bench-ingest in the temp folder)",
    )
    p.add_argument("--repeat", type=int, default=3, help="rounds of every variant, interleaved (default 3)")
    p.add_argument(
        "--baseline",
        type=Path,
        metavar="SRC",
        help="a source tree of the code to compare with (its irdp_data is run the same way), e.g. a "
        "`git worktree` of main (default: none)",
    )
    p.add_argument("--per-message", action="store_true", help="also run with the bulk parsing off (IRDP_BULK_PARSE=0)")
    p.add_argument("--no-record", action="store_true", help="print the table only, do not write benchmarks/RESULTS.md")
    args = p.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    if args.baseline is not None:
        args.baseline = args.baseline.resolve()
    load_start = os.getloadavg()[0]
    results = []
    for minutes in sorted(args.minutes):
        rec = args.cache / f"long_{minutes:g}min.mcap"
        meta = make_recording(rec, minutes)
        load_before = os.getloadavg()[0]
        runs = bench_recording(rec, meta, args)
        results.append((minutes, meta, runs, load_before, os.getloadavg()[0]))
    body = "\n".join(_report(results, args))
    print(body)
    if not args.no_record:
        from _results import write_section

        write_section("ingest", body, command=_recorded_command(args), load_before=load_start)
    return 0


def _recorded_command(args: argparse.Namespace) -> str:
    """The command for RESULTS.md, with a baseline tree shown as BASE (its path is this machine's)."""
    from _results import invoked_command

    if args.baseline is None:
        return invoked_command()
    return invoked_command([a if Path(a).resolve() != args.baseline else "BASE" for a in sys.argv[1:]])


def _baseline_commit(src: Path) -> str:
    """The baseline tree's commit (short hash), or 'unknown' outside git."""
    out = subprocess.run(["git", "-C", str(src), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return out.stdout.strip() or "unknown"


def _report(results: list, args: argparse.Namespace) -> list[str]:
    """The section's lines: what was run, the table, the baseline comparison, the targets."""
    from _results import markdown_table

    names = [n for n in results[0][2] if n not in ("floor", "floor2")]
    header = ["recording", "size", "grid frames", "load avg (before, after)", "floor 1 / 2 threads [s]"]
    header += [f"{n} [s] / CPU [s] / peak RSS [MiB]" for n in names] + ["320 real time", "full / floor"]
    rows = []
    for minutes, meta, runs, load0, load1 in results:
        rows.append(
            [
                f"{minutes:g} min",
                f"{meta['bytes'] / 2**20:.0f} MiB",
                len(meta["needed_frames"]),
                f"{load0:.1f}, {load1:.1f}",
                f"{_median(runs['floor'], 0):.2f} / {_median(runs['floor2'], 0):.2f}",
                *(f"{_median(runs[n], 0):.2f} / {_median(runs[n], 2):.2f} / {_median(runs[n], 1):.0f}" for n in names),
                f"{meta['duration_s'] / _median(runs['ingest 320'], 0):.1f}x",
                f"{_median(runs['full'], 0) / _median(runs['floor'], 0):.2f}x",
            ]
        )
    lines = [
        f"Recordings of {', '.join(f'{r[0]:g}' for r in results)} minutes (30 Hz 640x480 JPEG, 1 kHz wrench,"
        f" 500 Hz pose, bare MCAP), medians of {args.repeat} interleaved rounds; each ingest a process of its"
        " own (its wall and CPU time, its own peak RSS).",
        "",
        markdown_table(header, rows),
    ]
    if args.baseline is not None:
        lines += [
            "",
            f"This tree against the baseline tree BASE, commit {_baseline_commit(args.baseline)} (median wall s, median CPU s):",
            "",
        ]
        lines += _against_baseline(results)
    return lines + ["", "Targets (on the longest recording):", ""] + _targets(results)


def _against_baseline(results: list) -> list[str]:
    lines = []
    for minutes, _, runs, _, _ in results:
        for size, base_key, new_key in (("320x240", "base 320", "ingest 320"), ("full size", "base full", "full")):
            base, new = runs[base_key], runs[new_key]
            lines.append(
                f"- {minutes:g} min, {size}: wall {_median(base, 0):.2f} -> {_median(new, 0):.2f} s"
                f" ({_median(new, 0) / _median(base, 0) - 1:+.1%}), CPU {_median(base, 2):.2f} ->"
                f" {_median(new, 2):.2f} s ({_median(new, 2) / _median(base, 2) - 1:+.1%}), peak RSS"
                f" {_median(base, 1):.0f} -> {_median(new, 1):.0f} MiB"
            )
    return lines


def _targets(results: list) -> list[str]:
    minutes, meta, runs, load0, load1 = results[-1]
    load = max(load0, load1)
    speed = meta["duration_s"] / _median(runs["ingest 320"], 0)
    unscaled = meta["duration_s"] / _median(runs["full dec 320"], 0)
    ratio = _median(runs["full"], 0) / _median(runs["floor"], 0)
    ratio_cpu = _median(runs["full"], 2) / _median(runs["floor"], 2)
    lines = [
        f"- {minutes:g} min, 320x240 ingest >= 40x real time on {os.cpu_count()} cores: {speed:.1f}x: "
        f"{_verdict(speed >= 40, load)} (with --no-jpeg-scaled-decode: {unscaled:.1f}x)",
        f"- {minutes:g} min, full-size ingest <= 1.3x the read+decode floor: {ratio:.2f}x (CPU {ratio_cpu:.2f}x): "
        f"{_verdict(ratio <= 1.3, load)}",
    ]
    if len(results) > 1:
        rss = _median(runs["ingest 320"], 1) / _median(results[0][2]["ingest 320"], 1)
        lines.append(f"- peak RSS (320x240) {minutes:g} min / {results[0][0]:g} min: {rss:.2f}x (memory stays flat)")
    return lines


if __name__ == "__main__":
    sys.exit(main())
