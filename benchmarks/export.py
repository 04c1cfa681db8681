"""Export / import speed against a same-run baseline: reading every array of the dataset once.

    python benchmarks/export.py                 # 10 hole_insert episodes at 96x96
    python benchmarks/export.py --episodes 4 --size 48

Records simulator episodes (pipelines.sim.record), ingests them, then times in this process:
  read       every array of every episode read from the Zarr store (the baseline: 1.00x)
  dp         export_dp: the same arrays re-encoded as Zarr v2 + the action
  lerobot    export_lerobot, h264 crf 18: parquet tables + MP4 encoding + stats
  import     import_lerobot of that export: MP4 decoding + physics + the store's commits
Each row: wall seconds, ms per step, ratio to `read`, output size. Also the video loss (mean
absolute error of the imported frames, grey levels). No targets: the table goes to RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from _results import markdown_table, write_section

os.environ.setdefault("MUJOCO_GL", "egl")


def _size_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 2**20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=10, help="simulator episodes to record (default 10)")
    ap.add_argument("--size", type=int, default=96, help="square camera size in pixels (default 96)")
    args = ap.parse_args()
    load_before = os.getloadavg()[0]

    from irdp_data.cli import main as irdp_data
    from irdp_data.export.dp import export_dp
    from irdp_data.export.lerobot import export_lerobot
    from irdp_data.export.lerobot_import import import_lerobot
    from irdp_data.store import open_dataset
    from pipelines.sim.env import make_env
    from pipelines.sim.record import record_episode

    tmp = Path(tempfile.mkdtemp(prefix="irdp-bench-export-"))
    try:
        env = make_env("hole_insert", seed=0, image_size=(args.size, args.size), camera_rate_hz=30)
        files = [str(record_episode(env, s, tmp / f"ep{s:03d}.mcap").path) for s in range(1, args.episodes + 1)]
        ds_path = tmp / "ds.zarr"
        assert irdp_data(["ingest", *files, "--out", str(ds_path), "--no-progress"]) == 0
        ds = open_dataset(ds_path)
        n = ds.n_steps

        def read() -> None:
            for i in range(ds.n_episodes):
                ds.episode(i)

        jobs = [
            ("read", read, ds_path),
            ("dp", lambda: export_dp(ds_path, tmp / "dp.zarr", progress=False), tmp / "dp.zarr"),
            ("lerobot", lambda: export_lerobot(ds_path, tmp / "lr", progress=False), tmp / "lr"),
            ("import", lambda: import_lerobot(tmp / "lr", tmp / "back.zarr", progress=False), tmp / "back.zarr"),
        ]
        rows = []
        for name, fn, out in jobs:
            t0 = time.perf_counter()
            fn()
            rows.append((name, time.perf_counter() - t0, _size_mb(out)))
        base = rows[0][1]
        table = markdown_table(
            ["job", "wall s", "ms/step", "x read", "size MB"],
            [
                [name, f"{wall:.2f}", f"{1e3 * wall / n:.2f}", f"{wall / base:.2f}", f"{size:.2f}"]
                for name, wall, size in rows
            ],
        )
        a = ds.arrays["camera0_rgb"][:n].astype(np.int16)
        b = open_dataset(tmp / "back.zarr").arrays["camera0_rgb"][:n].astype(np.int16)
        err = np.abs(a - b).mean(axis=(1, 2, 3))
        body = (
            f"{args.episodes} hole_insert episodes, {n} steps, {args.size}x{args.size} camera, in one process; "
            f"`read` (every array once) is the baseline:\n\n{table}\n\nVideo loss (h264 crf 18): mean abs "
            f"{err.mean():.2f} grey levels, worst frame {err.max():.2f}."
        )
        print(body)
        write_section("export", body, load_before=load_before)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
