"""Look at a dataset episode or a raw recording in the Rerun viewer.

  irdp-data viz flip.zarr --episode 3                 # opens the native Rerun viewer
  irdp-data viz flip.zarr --episode 3 --save ep3.rrd  # headless: a recording file to share
  irdp-data viz flip.zarr --save ep0.rrd --jpeg-quality 0   # camera frames raw (exact) instead of JPEG q90
  irdp-data viz flip.zarr --episode 3 --png ep3.png   # force / virtual-target plots as a PNG
  irdp-data viz demo.mcap --save raw.rrd              # a raw recording, every stream at its native rate
  irdp-data viz flip.zarr --serve                     # web viewer on 127.0.0.1 (forward the ports over ssh)

Datasets show the camera frame (as JPEG, --jpeg-quality), the TCP frame and path in 3D, the
world force as an arrow at the TCP, the virtual target (point and line from the TCP, coloured by
k_adp), the compliance ellipsoid, and plots of wrench (TCP and world), |f| with f_min / f_max,
k_adp and the TCP-to-target distance, on two timelines: `time` (header stamps) and `step` (grid
index); with --chunks also the action chunk the training loader builds at each step, back in world.
Raw recordings show each topic at its own rate on `time` (log time), with the interval between
header stamps plotted per topic and gaps / repeated stamps listed in a log panel.
--save and --png write files only; --serve also writes a recording (to --save or a temporary
file) and serves it until Ctrl-C; with none of them the native viewer is spawned.
"""

from __future__ import annotations

import argparse
import signal
import tempfile
import time
from pathlib import Path
from typing import Any

from irdp_data.errors import DatasetError

__all__ = ["HELP", "add_arguments", "run"]

HELP = "show a dataset episode or a raw recording in the Rerun viewer (or save .rrd / .png)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "source", type=Path, help="a dataset (.zarr folder) or a recording (.mcap, ROS 2 bag folder, .bag)"
    )
    parser.add_argument(
        "--episode", type=int, default=0, help="dataset episode index, negative counts from the end (default 0)"
    )
    parser.add_argument(
        "--save", type=Path, metavar="FILE.rrd", help="write a Rerun recording instead of spawning a viewer"
    )
    parser.add_argument(
        "--png", type=Path, metavar="FILE.png", help="write the force / virtual-target plots of the episode (datasets)"
    )
    parser.add_argument("--serve", action="store_true", help="serve a web viewer on 127.0.0.1 until Ctrl-C")
    parser.add_argument(
        "--port", type=int, default=9876, help="--serve: gRPC port the web viewer reads from (default 9876)"
    )
    parser.add_argument(
        "--web-port", type=int, default=9090, help="--serve: HTTP port of the web viewer (default 9090)"
    )
    parser.add_argument(
        "--force-scale",
        type=float,
        default=None,
        metavar="M_PER_N",
        help="datasets: arrow length per newton of world force (default 0.01 m/N)",
    )
    parser.add_argument(
        "--jpeg-quality",
        type=int,
        default=None,
        metavar="Q",
        help="datasets: camera frames logged as JPEG of quality Q, 1-100 (default 90: a small .rrd); "
        "0 logs the stored RGB arrays unchanged (exact values; files 4-15x larger, docs/viewer.md)",
    )
    parser.add_argument(
        "--chunks",
        action="store_true",
        help="datasets: also draw the action chunks the training loader builds, mapped back to world (imports torch)",
    )
    parser.add_argument(
        "--horizon", type=int, default=None, help="--chunks: steps per action chunk (default: the loader's, 16)"
    )
    parser.add_argument("--topics", nargs="+", metavar="TOPIC", help="recordings: only these topics (default all)")
    parser.add_argument(
        "--gap-factor",
        type=float,
        default=None,
        help="recordings: a stamp interval above this many times the topic's median is a gap (default 2)",
    )


def _is_dataset(path: Path) -> bool:
    return (path / "zarr.json").is_file() or path.suffix == ".zarr"


def _dataset_job(args: argparse.Namespace) -> tuple[str, Any, Any, Any]:
    """(recording id, blueprint, log function, episode) for one dataset episode."""
    from irdp_data.store import open_dataset
    from viewer.blueprint import dataset_blueprint
    from viewer.dataset_view import REQUIRED_KEYS, DatasetViewOptions, log_dataset_episode, stiffness_params_from_attrs

    ds = open_dataset(args.source)
    missing = [k for k in REQUIRED_KEYS if k not in ds.arrays]
    if missing:
        raise DatasetError(
            f"{args.source}: missing arrays {missing}; expected the dataset contract's {list(REQUIRED_KEYS)}"
        )
    sl = ds.episode_slice(args.episode)
    index = args.episode % ds.n_episodes  # episode_slice has checked the range
    episode = ds.episode(index)
    params = stiffness_params_from_attrs(ds.attrs)
    given = {"force_scale_m_per_n": args.force_scale, "jpeg_quality": args.jpeg_quality}
    options = DatasetViewOptions(**{k: v for k, v in given.items() if v is not None})
    blueprint = dataset_blueprint(has_camera="camera0_rgb" in episode)
    print(f"{args.source}: episode {index} of {ds.n_episodes}, {sl.stop - sl.start} steps", flush=True)
    chunk_cfg = _chunk_config(args) if args.chunks else None

    def log(rec: Any) -> None:
        log_dataset_episode(rec, episode, params, options)
        if chunk_cfg is not None:
            from viewer.chunk_view import log_action_chunks

            log_action_chunks(rec, args.source, index, episode, chunk_cfg, params)

    return f"{args.source.name}:episode{index}", blueprint, log, (episode, params, index)


def _chunk_config(args: argparse.Namespace) -> Any:
    from irdp_model.windows import WindowConfig

    return WindowConfig() if args.horizon is None else WindowConfig(horizon=args.horizon)


def _recording_job(args: argparse.Namespace) -> tuple[str, Any, Any, None]:
    from viewer.recording_view import RecordingViewOptions, log_recording_file, plan_recording

    options = RecordingViewOptions() if args.gap_factor is None else RecordingViewOptions(gap_factor=args.gap_factor)
    plan = plan_recording(args.source, args.topics)
    return f"{args.source.name}", plan.blueprint(), lambda rec: log_recording_file(rec, plan, options), None


def _serve(rrd: Path, grpc_port: int, web_port: int) -> int:
    from viewer.session import LOOPBACK, serve_file

    def _stop(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _stop)  # a SIGTERM must not orphan the server
    proc = serve_file(rrd, grpc_port, web_port)
    try:
        url = f"rerun%2Bhttp%3A%2F%2F{LOOPBACK}%3A{grpc_port}%2Fproxy"
        print(f"web viewer: http://{LOOPBACK}:{web_port}/?url={url}  (Ctrl-C to stop)", flush=True)
        return proc.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except Exception:
                proc.kill()
        signal.signal(signal.SIGTERM, previous)


def run(args: argparse.Namespace) -> int:
    from viewer.session import ViewerError, record_to_file, spawn_viewer

    if not args.source.exists():
        raise DatasetError(f"{args.source}: no such dataset or recording")
    is_dataset = _is_dataset(args.source)
    if args.png is not None and not is_dataset:
        raise ViewerError(f"{args.source}: --png renders a dataset episode; for a raw recording use --save")
    recording_id, blueprint, log, extra = (_dataset_job if is_dataset else _recording_job)(args)
    if args.png is not None:
        from viewer.png import render_episode_png

        episode, params, index = extra
        render_episode_png(episode, args.png, params, title=f"{args.source.name}, episode {index}")
        print(f"wrote {args.png}", flush=True)
    if args.save is None and not args.serve:
        if args.png is None:
            spawn_viewer(recording_id, blueprint, log)
        return 0
    with tempfile.TemporaryDirectory(prefix="irdp-viz-") as tmp:
        target = args.save if args.save is not None else Path(tmp) / "view.rrd"
        t0 = time.perf_counter()
        record_to_file(target, recording_id, blueprint, log)
        if args.save is not None:
            print(
                f"wrote {target} ({target.stat().st_size / 1e6:.1f} MB) in {time.perf_counter() - t0:.2f} s", flush=True
            )
        if args.serve:
            return _serve(target, args.port, args.web_port)
    return 0
