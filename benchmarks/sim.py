"""Recording real-time factor per task: sim seconds per wall second, camera on (target >= 5x).

    MUJOCO_GL=egl python benchmarks/sim.py [--episodes 3] [--image-size 128x128] [--strict]

For each task it times, on the same machine in the same run:
- baseline: the teacher driving the env with the 10 Hz policy camera only (no recording);
- record:   `record_episode` as `irdp-sim record` runs it (30 Hz JPEG camera, 500 Hz wrench and
            pose messages, MCAP with zstd chunks).
and prints both real-time factors and their ratio (the recording overhead), kept in RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from _results import invoked_command, markdown_table, write_section

os.environ.setdefault("MUJOCO_GL", "egl")

TARGET_RT = 5.0


def _drive(env, seed: int) -> float:
    obs = env.reset(seed)
    teacher = env.task.make_teacher(env)
    while True:
        res = env.step(*teacher.act(obs))
        obs = res.obs
        if res.done:
            return env.t_ns / 1e9


def main(argv: list[str] | None = None) -> int:
    from pipelines.sim.env import make_env
    from pipelines.sim.record import CAMERA_RATE_HZ, record_episode
    from pipelines.sim.record_cli import parse_image_size
    from pipelines.sim.tasks import TASK_NAMES

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--image-size", default="128x128")
    ap.add_argument("--strict", action="store_true", help="exit 1 when the target is not met")
    args = ap.parse_args(argv)
    size = parse_image_size(args.image_size)
    load_before = os.getloadavg()[0]
    ok, rows = True, []
    with tempfile.TemporaryDirectory() as tmp:
        for task in TASK_NAMES:
            env10 = make_env(task, seed=0, image_size=size, camera_rate_hz=10)
            env30 = make_env(task, seed=0, image_size=size, camera_rate_hz=CAMERA_RATE_HZ)
            seeds = range(1000, 1000 + args.episodes)
            t0 = time.perf_counter()
            sim_base = sum(_drive(env10, s) for s in seeds)
            wall_base = time.perf_counter() - t0
            t0 = time.perf_counter()
            sim_rec, size_b = 0.0, 0
            for s in seeds:
                path = Path(tmp) / f"{task}_{s}.mcap"
                sim_rec += record_episode(env30, s, path).duration_s
                size_b += path.stat().st_size
            wall_rec = time.perf_counter() - t0
            rt_base, rt_rec = sim_base / wall_base, sim_rec / wall_rec
            ok &= rt_rec >= TARGET_RT
            rows.append(
                [
                    task,
                    f"{sim_rec:.1f}",
                    f"{rt_base:.1f}x",
                    f"{rt_rec:.1f}x",
                    f"{rt_rec / rt_base:.2f}",
                    f"{size_b / 1e6 / sim_rec:.2f}",
                ]
            )
            env10.close()
            env30.close()
    header = ["task", "sim s", "baseline RT", "record RT", "record / baseline", "MB per sim s"]
    body = (
        f"Camera {size[0]}x{size[1]}, {args.episodes} episodes per task; baseline: the teacher driving the env "
        f"without recording, same run:\n\n{markdown_table(header, rows)}\n\n"
        f"Target: record RT >= {TARGET_RT:g}x: {'met' if ok else 'NOT met'}."
    )
    print(body)
    write_section("sim", body, command=f"MUJOCO_GL=egl {invoked_command()}", load_before=load_before)
    return 1 if args.strict and not ok else 0


if __name__ == "__main__":
    sys.exit(main())
