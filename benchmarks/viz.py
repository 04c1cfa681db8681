"""Seconds of Rerun logging per minute of data, columnar (`irdp-data viz`) against a per-row `rr.log` loop.

Run: .venv/bin/python benchmarks/viz.py [--minutes 3] [--image 96x96]  (the tables go to RESULTS.md too)

Times are the best of 3 runs. Both loggers write the same entities of the same synthetic episode (10 Hz grid, one camera) to an
.rrd file, flush included. The per-row loop is the baseline measured in the same run; the table
gives seconds per minute of data for each and their ratio. A second table times a raw recording
(30 Hz JPEG camera, 1 kHz wrench, 500 Hz pose): reading + decoding the messages alone, and the
whole `log_recording` (reading included), per minute of recording.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "viewer"))
from viewer_data import camera_like_frames, helix_episode  # noqa: E402  (the test suite's synthetic episode)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import markdown_table, write_section  # noqa: E402

from irdp_data.compliance import StiffnessParams  # noqa: E402
from viewer import entities as ent  # noqa: E402
from viewer.dataset_view import DatasetViewOptions, compliance_ellipsoids, log_dataset_episode, seconds_to_ns  # noqa: E402
from viewer.series import stiffness_colors  # noqa: E402
from viewer.session import record_to_file  # noqa: E402


def _log_rowwise(rec, episode: dict[str, np.ndarray], params: StiffnessParams) -> None:
    """The baseline: the same entities, one `rr.log` per entity and row."""
    import rerun as rr

    opts = DatasetViewOptions()
    t_ns = seconds_to_ns(episode["timestamp"])
    pos, force = episode["tcp_pos"].astype(np.float64), episode["wrench_world"][:, :3].astype(np.float64)
    colors = stiffness_colors(episode["stiffness"], params)
    half_sizes, quats = compliance_ellipsoids(force, params, opts.compliance_scale_m)
    norm = np.linalg.norm(force, axis=1)
    dist_mm = 1000 * np.linalg.norm(episode["virtual_target"] - pos, axis=1)
    for i in range(len(t_ns)):
        rec.set_time(ent.TIME, timestamp=np.datetime64(int(t_ns[i]), "ns"))
        rec.set_time(ent.STEP, sequence=i)
        rec.log(f"{ent.CAMERA}/rgb", rr.Image(episode["camera0_rgb"][i]))
        rec.log(ent.TCP, rr.Transform3D(translation=pos[i], quaternion=episode["tcp_quat"][i]))
        rec.log(ent.FORCE_ARROW, rr.Arrows3D(origins=[pos[i]], vectors=[force[i] * opts.force_scale_m_per_n]))
        rec.log(ent.VIRTUAL_TARGET, rr.Points3D([episode["virtual_target"][i]], colors=[colors[i]]))
        rec.log(ent.TCP_TO_TARGET, rr.LineStrips3D([[pos[i], episode["virtual_target"][i]]], colors=[colors[i]]))
        rec.log(
            ent.STIFFNESS_ELLIPSOID,
            rr.Ellipsoids3D(centers=[pos[i]], half_sizes=[half_sizes[i]], quaternions=[quats[i]]),
        )
        for entity, value in (
            (ent.FORCE_TCP, episode["wrench_tcp"][i, :3]),
            (ent.TORQUE_TCP, episode["wrench_tcp"][i, 3:]),
            (ent.FORCE_WORLD, episode["wrench_world"][i, :3]),
            (ent.TORQUE_WORLD, episode["wrench_world"][i, 3:]),
            (ent.FORCE_NORM_SERIES, norm[i]),
            (ent.STIFFNESS, episode["stiffness"][i]),
            (ent.TCP_TO_TARGET_DISTANCE, dist_mm[i]),
        ):
            rec.log(entity, rr.Scalars(value))


REPEATS = 3  # best of: other jobs share this machine, the minimum is the least disturbed run


def _time_it(fn, path: Path) -> float:
    best = float("inf")
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        record_to_file(path, "bench", None, fn)
        best = min(best, time.perf_counter() - t0)
    return best


def _dataset_table(minutes: float, image_hw: tuple[int, int], tmp: Path) -> str:
    params = StiffnessParams()
    n = int(round(minutes * 600))
    episode = helix_episode(n, image_hw=None)
    episode["camera0_rgb"] = camera_like_frames(n, image_hw)  # smooth frames: JPEG sizes like a camera's
    # warm-up (imports, first-call costs) on a short episode, for both loggers
    short = {k: v[:20] for k, v in episode.items()}
    raw = DatasetViewOptions(jpeg_quality=0)
    _time_it(lambda rec: log_dataset_episode(rec, short, params), tmp / "warm.rrd")
    _time_it(lambda rec: _log_rowwise(rec, short, params), tmp / "warm.rrd")
    rows = []
    for name, fn in (
        ("columnar, raw frames (--jpeg-quality 0)", lambda rec: log_dataset_episode(rec, episode, params, raw)),
        ("per-row rr.log loop, raw (baseline)", lambda rec: _log_rowwise(rec, episode, params)),
        ("columnar, JPEG q90 (the default)", lambda rec: log_dataset_episode(rec, episode, params)),
    ):
        seconds = _time_it(fn, tmp / "bench.rrd")
        rows.append((name, seconds, seconds / minutes, (tmp / "bench.rrd").stat().st_size / 1e6))
    table = markdown_table(
        ["logger", "total [s]", "s per min of data", "file [MB]"],
        [[name, f"{s:.3f}", f"{per_min:.3f}", f"{mb:.1f}"] for name, s, per_min, mb in rows],
    )
    return (
        f"Dataset episode: {minutes:g} min at 10 Hz ({n} steps), camera {image_hw[1]}x{image_hw[0]}, written to an "
        f".rrd, best of {REPEATS}:\n\n{table}\n\nColumnar over the per-row loop: {rows[1][1] / rows[0][1]:.1f}x "
        f"faster; file size, JPEG q90 over raw: {rows[2][3] / rows[0][3]:.2f}x."
    )


def _raw_table(seconds_of_data: float, tmp: Path) -> str:
    from irdp_data.images import encode_image
    from irdp_data.readers import open_recording
    from irdp_data.writers import RecordingWriter
    from viewer.recording_view import log_recording, plan_recording

    path = tmp / "bench.mcap"
    rng = np.random.default_rng(0)
    frame = encode_image(rng.integers(0, 256, (96, 96, 3), np.uint8))
    t0 = 1_767_000_000 * 10**9
    with RecordingWriter(path, "mcap") as w:
        for i in range(int(seconds_of_data * 1000)):
            t = t0 + i * 1_000_000
            w.write_wrench("/ft", t, t, [0.0, 0.0, np.sin(i / 300), 0.0, 0.0, 0.0])
            if i % 2 == 0:
                w.write_pose("/tcp", t, t, [0.4, 0.0, 0.2], [0.0, 0.0, 0.0, 1.0])
            if i % 33 == 0:
                w.write_compressed_image("/cam", t, t, frame)
    plan = plan_recording(path)
    t_read = float("inf")
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        with open_recording(path) as recording:
            n_msgs = sum(1 for _ in recording.messages([s.topic for s in plan.streams]))
        t_read = min(t_read, time.perf_counter() - t0)

    def _log(rec):
        with open_recording(path) as recording:
            log_recording(rec, recording, plan, progress=False)

    t_all = _time_it(_log, tmp / "raw.rrd")
    minutes = seconds_of_data / 60
    stages = (
        ("read + decode messages only", t_read),
        ("log_recording (reading included)", t_all),
        ("logging share (difference)", t_all - t_read),
    )
    table = markdown_table(
        ["stage", "total [s]", "s per min of data"], [[name, f"{s:.3f}", f"{s / minutes:.3f}"] for name, s in stages]
    )
    return (
        f"Raw recording: {seconds_of_data:g} s, {n_msgs} messages (1 kHz wrench, 500 Hz pose, 30 Hz 96x96 JPEG):"
        f"\n\n{table}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--minutes", type=float, default=3.0, help="dataset episode length in minutes of data (default 3)"
    )
    parser.add_argument("--image", default="96x96", help="camera size WxH (default 96x96, the simulator's)")
    parser.add_argument("--raw-seconds", type=float, default=20.0, help="raw recording length (default 20 s)")
    args = parser.parse_args()
    w, h = (int(v) for v in args.image.lower().split("x"))
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        body = _dataset_table(args.minutes, (h, w), Path(tmp)) + "\n\n" + _raw_table(args.raw_seconds, Path(tmp))
    print(body)
    write_section("viz", body, load_before=load_before)
    return 0


if __name__ == "__main__":
    sys.exit(main())
