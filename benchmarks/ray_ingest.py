"""`irdp-data ingest --ray` throughput per worker, and the single committer's cost per episode (not a test).

  python benchmarks/ray_ingest.py                       # 6 files of 15 s, Ray with 1 and 2 worker CPUs
  python benchmarks/ray_ingest.py --files 8 --seconds 30 --workers 1 2 4

Recordings as benchmarks/ingest.py writes them (30 Hz 640x480 JPEG, 1 kHz wrench, 500 Hz pose),
ingested with --image-size 320x240. In the same run:
  jobs1     ingest_files one file after another in this process (the --jobs 1 baseline);
  ray W     a local Ray cluster of W CPUs (ray.init(num_cpus=W)); the cluster start is timed apart,
            the batch from the first task submitted to the last episode committed;
  commit    stages.py's commit_stage alone (lock, journal, copy of a staged episode into the target),
            per episode, on stages made beforehand: the serial part every --ray batch goes through.
Prints recording seconds per wall second (total and per worker), the speed-up over jobs1, and how
many workers one committer can keep up with (ingest time per file / commit time per file). The
machine's 1-minute load average is printed beside the numbers: on a shared machine they move.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from ingest import make_recording  # noqa: E402  (the same recordings as the ingest benchmark)

from irdp_data.config import config_to_dict  # noqa: E402
from irdp_data.ingest.batch import ingest_files  # noqa: E402
from irdp_data.ingest.stages import commit_stage, remove_stage, stage_worker  # noqa: E402
from irdp_data.ingest_config import IngestConfig  # noqa: E402
from irdp_data.store import open_dataset  # noqa: E402


def _load() -> str:
    return f"{os.getloadavg()[0]:.1f}"


def _same(a: Path, b: Path) -> bool:
    x, y = open_dataset(a), open_dataset(b)
    if x.episode_ends.tolist() != y.episode_ends.tolist():
        return False
    return all(
        np.array_equal(np.asarray(x.arrays[k][: x.n_steps]), np.asarray(y.arrays[k][: y.n_steps])) for k in x.keys
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=int, default=6, help="number of recordings (default 6)")
    ap.add_argument("--seconds", type=float, default=15.0, help="length of each recording in seconds (default 15)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="Ray cluster sizes in CPUs (default 1 2)")
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "irdp-bench-ray"), help="recordings folder")
    args = ap.parse_args()
    import ray

    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    # Lengths differ by 0.1 s so that every file has its own sha256 (the batch skips duplicates).
    lengths_s = [args.seconds + 0.1 * i for i in range(args.files)]
    recs = [cache / f"rec_{s:g}s.mcap" for s in lengths_s]
    for p, s in zip(recs, lengths_s):
        make_recording(p, s / 60.0)
    rec_s = sum(lengths_s)
    cfg = IngestConfig(image_size=(320, 240))
    work = Path(tempfile.mkdtemp(prefix="irdp-bench-ray-"))
    rows: list[tuple[str, ...]] = []
    try:
        base = work / "jobs1.zarr"
        load0 = _load()
        t0 = time.perf_counter()
        ingest_files([str(p) for p in recs], base, cfg, progress=False)
        t_base = time.perf_counter() - t0
        rows.append(
            ("jobs1", "1", "-", f"{t_base:.1f}", f"{rec_s / t_base:.1f}", f"{rec_s / t_base:.1f}", "1.00", "yes", load0)
        )
        for w in args.workers:
            load0 = _load()
            t0 = time.perf_counter()
            ray.init(num_cpus=w, include_dashboard=False)
            t_start = time.perf_counter() - t0
            try:
                out = work / f"ray{w}.zarr"
                t0 = time.perf_counter()
                ingest_files([str(p) for p in recs], out, cfg, progress=False, ray="local")
                t = time.perf_counter() - t0
            finally:
                ray.shutdown()
            same = "yes" if _same(base, out) else "NO"
            rows.append(
                (
                    f"ray {w}",
                    str(w),
                    f"{t_start:.1f}",
                    f"{t:.1f}",
                    f"{rec_s / t:.1f}",
                    f"{rec_s / t / w:.1f}",
                    f"{t_base / t:.2f}",
                    same,
                    load0,
                )
            )
        # The committer alone: stage every file first, then time only the commits.
        resolved = config_to_dict(cfg)
        root = {"ingest_config": resolved, "stiffness_params": resolved["stiffness"]}
        target = work / "commit.zarr"
        staged = [stage_worker(str(p), str(target), cfg, 0, progress=False) for p in recs]
        load0 = _load()
        t0 = time.perf_counter()
        for report, stage in staged:
            commit_stage(Path(stage), target, root, report)
            remove_stage(Path(stage))
        t_commit = (time.perf_counter() - t0) / len(staged)
        steps = open_dataset(target).n_steps / len(staged)
        mb = sum(f.stat().st_size for f in target.rglob("*") if f.is_file()) / 1e6 / len(staged)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(
        f"{args.files} recordings of {args.seconds:g} s (640x480 JPEG at 30 Hz, stored 320x240), {os.cpu_count()} CPUs"
    )
    head = ("run", "workers", "start s", "batch s", "rec s/s", "per worker", "vs jobs1", "same", "load")
    print("  ".join(f"{h:>10}" for h in head))
    for r in rows:
        print("  ".join(f"{c:>10}" for c in r))
    per_file = t_base / args.files
    print(
        f"commit: {t_commit * 1e3:.0f} ms per episode ({steps:.0f} steps, {mb:.1f} MB stored), load {load0}; "
        f"ingest {per_file:.2f} s per file in jobs1: one committer keeps up with ~{per_file / t_commit:.0f} workers"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
