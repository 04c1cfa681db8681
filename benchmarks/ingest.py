"""Ingest speed and memory against the floor, on long recordings (not a test).

  python benchmarks/ingest.py            # 1-minute and 5-minute recordings, cached under /tmp
  python benchmarks/ingest.py --minutes 1 3 --cache /tmp/irdp-bench-ingest

Recordings: 30 Hz 640x480 JPEG camera (camera-like detail), 1 kHz wrench, 500 Hz pose, written
with RecordingWriter as bare MCAP. For each one, in the same run:
  floor       read every message of the file (the project's reader) and decode, at full size and
              on one thread, exactly the JPEG frames the 10 Hz grid needs; nothing else;
  floor2      the same with the decodes on two threads (what both cores can give);
  ingest      `irdp-data ingest REC --image-size 320x240` as a subprocess (wall, CPU, peak RSS);
  ingest/msg  the same with the bulk parsing off (IRDP_BULK_PARSE=0: one call per message);
  full        `irdp-data ingest REC` at the recorded size (what the floor decodes);
and prints the ratios, the real-time factor (recording seconds per wall second), CPU seconds
(user + sys, which depend less on other jobs than wall time) and the load average, and the
peak RSS of the longest run against the shortest. Targets: 320x240 ingest >= 40x real time;
full-size ingest <= 1.3x floor; peak RSS of the 5-minute run within 1.2x of the 1-minute run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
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


def ingest_run(
    path: Path, workdir: Path, image_size: str | None = "320x240", bulk: bool = True
) -> tuple[float, float, float]:
    """(wall seconds, peak RSS MiB, CPU seconds) of `irdp-data ingest [--image-size ...]` as a subprocess."""
    out = workdir / f"{path.stem}.zarr"
    shutil.rmtree(out, ignore_errors=True)
    exe = Path(sys.executable).with_name("irdp-data")
    cmd = [str(exe), "ingest", str(path), "--out", str(out), "--no-progress"]
    if image_size is not None:
        cmd += ["--image-size", image_size]
    env = {**os.environ, "IRDP_BULK_PARSE": "1" if bulk else "0"}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, env=env)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"ingest failed ({proc.returncode}): {' '.join(cmd)}")
    shutil.rmtree(out, ignore_errors=True)
    return wall, usage.ru_maxrss / 1024.0, usage.ru_utime + usage.ru_stime  # Linux reports KiB


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minutes", type=float, nargs="+", default=[1.0, 5.0], help="recording lengths (default 1 5)")
    p.add_argument("--cache", type=Path, default=Path("/tmp/irdp-bench-ingest"), help="where the recordings are kept")
    args = p.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    rows = []
    load_before = os.getloadavg()
    for minutes in args.minutes:
        rec = args.cache / f"long_{minutes:g}min.mcap"
        meta = make_recording(rec, minutes)
        with tempfile.TemporaryDirectory(dir=args.cache) as work:
            floor_seconds(rec, meta["needed_frames"][:50], 1)  # warm the page cache
            floor1, floor1_cpu = floor_seconds(rec, meta["needed_frames"], 1)
            floor2, _ = floor_seconds(rec, meta["needed_frames"], 2)
            small = ingest_run(rec, Path(work))
            per_msg = ingest_run(rec, Path(work), bulk=False)
            full = ingest_run(rec, Path(work), image_size=None)
        rows.append((minutes, meta, floor1, floor2, floor1_cpu, small, per_msg, full))
    load = os.getloadavg()
    print(
        f"\ningest benchmark, {os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
        f"(at the start: {load_before[0]:.2f})"
    )
    print(
        "| recording | size | grid frames | floor 1 thread [s] | floor 2 threads [s] | ingest 320x240 [s] | real time "
        "| ingest, per message [s] | real time | ingest full size [s] | full / floor | full / floor2 | peak RSS [MiB] |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for minutes, meta, floor1, floor2, _, small, per_msg, full in rows:
        dur = meta["duration_s"]
        print(
            f"| {minutes:g} min | {meta['bytes'] / 2**20:.0f} MiB | {len(meta['needed_frames'])} | {floor1:.2f} | "
            f"{floor2:.2f} | {small[0]:.2f} | {dur / small[0]:.1f}x | {per_msg[0]:.2f} | {dur / per_msg[0]:.1f}x | "
            f"{full[0]:.2f} | {full[0] / floor1:.2f}x | {full[0] / floor2:.2f}x | {small[1]:.0f} / {full[1]:.0f} |"
        )
    if len(rows) > 1:
        print(
            f"\npeak RSS (320x240) {rows[-1][0]:g} min / {rows[0][0]:g} min: {rows[-1][5][1] / rows[0][5][1]:.2f}x (target <= 1.2x)"
        )
    # CPU seconds (user + sys, all threads / the subprocess) depend less on other jobs than wall time does.
    print(
        "\n| recording | floor 1 thread CPU [s] | ingest 320x240 CPU [s] | real time per CPU s | per message CPU [s] "
        "| full size CPU [s] | full / floor CPU |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for minutes, meta, _, _, floor_cpu, small, per_msg, full in rows:
        print(
            f"| {minutes:g} min | {floor_cpu:.2f} | {small[2]:.2f} | {meta['duration_s'] / small[2]:.1f}x | "
            f"{per_msg[2]:.2f} | {full[2]:.2f} | {full[2] / floor_cpu:.2f}x |"
        )
    worst = max(r[7][0] / r[2] for r in rows)
    slowest = min(r[1]["duration_s"] / r[5][0] for r in rows)
    print(
        f"full size / floor (worst): {worst:.2f}x (target <= 1.3x); 320x240 real time (slowest): {slowest:.1f}x (target >= 40x)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
