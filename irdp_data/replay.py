"""Replay a recording through the live observation path, as a robot would deliver it.

  irdp-data replay run.mcap --dataset flip.zarr --rows-out rows.npz
  irdp-data replay run.mcap --checkpoint runs/flip/last --rows-out rows.npz --actions-out targets.npz

Every message of the recording's camera, wrench and pose topics is decoded and handed, in log
time order, to `irdp_data.live.LiveObservations`, configured from the stored ingest
configuration of --dataset or --checkpoint (or --config FILE / the defaults); the grid rows it
completes are written to ROWS.npz under the keys of the dataset's `data/` arrays (plus
`t_ns`, the grid times in int64 ns, and `ready_log_ns`, the log time of the message that
completed each row: the latency a live loop would see). The rows equal `irdp-data ingest` of
the same recording with the same configuration, array for array and bit for bit: that is what
the command proves (tests/data/test_live.py checks it on MCAP, ROS 2 and ROS 1 recordings).

With --checkpoint and --actions-out the rows are also fed, one per control step, to the
policy's runner (consistent inference, --seed) and its targets are written (`pos_m`,
`quat_xyzw`, `chunk_row`, `fast_step`, `refreshed`); that part needs the torch stack, so the
`irdp-data` program adds it from above (`pipelines.replay_cli`).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.errors import MissingStreamError

__all__ = ["HELP", "add_arguments", "run", "write_rows", "replay_recording"]

HELP = "stream a recording through the live observation path; write its rows (and a policy's targets)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", metavar="RECORDING", help=".mcap file, ROS 2 bag directory or ROS 1 .bag")
    p.add_argument("--rows-out", required=True, metavar="ROWS.npz", help="where to write the rows (numpy .npz)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--dataset", metavar="DATASET", help="take the ingest configuration stored in this dataset")
    src.add_argument("--config", metavar="FILE", help="an ingest YAML/TOML config (default: the ingest's defaults)")
    p.add_argument(
        "--checkpoint",
        metavar="CK",
        help="checkpoint folder: its stored ingest configuration (unless --dataset/--config), and the policy for --actions-out",
    )


def _resolve(args: argparse.Namespace) -> Any:
    from irdp_data.config import load_config
    from irdp_data.ingest_config import IngestConfig, parse_image_size
    from irdp_data.live import ingest_config_from, stored_config

    if args.dataset or (args.checkpoint and not args.config):
        return stored_config(ingest_config_from(args.dataset or args.checkpoint))
    if args.config:
        from irdp_data.config import read_config_file

        data = read_config_file(args.config)
        if isinstance(data.get("image_size"), str):
            data["image_size"] = parse_image_size(data["image_size"])
        return load_config(IngestConfig, None, data)
    return IngestConfig()


def replay_recording(path: str | Path, cfg: Any, progress: Any = None, correction: Any = None) -> dict[str, np.ndarray]:
    """The rows LiveObservations completes for `path`'s messages fed in log order (numpy arrays);
    the wrench corrected as the ingest would (`correction`: another, e.g. none for calibrating)."""
    from irdp_data.ingest.streams import select_streams
    from irdp_data.ingest.tf_chain import TfChain, recording_correction
    from irdp_data.live import LiveObservations
    from irdp_data.messages import wrench_frame_is_base
    from irdp_data.readers import open_recording

    path = Path(path)
    if not path.exists():
        raise MissingStreamError("no such file or directory", file=str(path))
    chunks: list[dict[str, np.ndarray]] = []
    ready: list[np.ndarray] = []
    with open_recording(path) as rec:
        choice = select_streams(rec, cfg)
        wrench_frame = cfg.wrench_frame or ("world" if wrench_frame_is_base(choice.msgtypes["wrench"]) else "tcp")
        tf = TfChain.for_recording(rec, choice, cfg)
        if correction is None:
            correction = recording_correction(rec, choice, cfg, wrench_frame)[0]
        live = LiveObservations(
            cfg,
            wrench_frame=wrench_frame,
            camera="camera" in choice.topics,
            topics=dict(choice.topics),
            tf_chain=tf,
            source=str(path),
            correction=correction,
        )
        kinds_of: dict[str, list[str]] = {}
        for kind, topic in choice.topics.items():
            kinds_of.setdefault(topic, []).append(kind)
        if tf is not None and tf.static_topic:
            kinds_of.setdefault(tf.static_topic, []).append("tf_static")

        def collect(log_t_ns: int) -> None:
            rows = live.pop_rows()
            if rows is not None:
                chunks.append(rows)
                ready.append(np.full(len(rows["timestamp"]), log_t_ns, np.int64))

        for n, raw in enumerate(rec.messages(list(kinds_of))):
            for kind in kinds_of[raw.topic]:
                live.add(kind, raw.msg)
            collect(raw.log_t_ns)
            if progress is not None and n % 1024 == 0:
                progress(raw.log_t_ns - rec.start_ns)
        live.finish()
        collect(rec.end_ns)
    if not chunks:
        raise MissingStreamError("the streams never overlapped: no row", file=str(path))
    out = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
    out["t_ns"] = np.round(out["timestamp"] * 1e9).astype(np.int64)
    out["ready_log_ns"] = np.concatenate(ready)
    return out


def run(args: argparse.Namespace) -> int:
    write_rows(args)
    return 0


def write_rows(args: argparse.Namespace) -> dict[str, np.ndarray]:
    """Replay `args.recording` and write its rows to `args.rows_out`; returns the rows."""
    cfg = _resolve(args)
    t0 = time.perf_counter()
    rows = replay_recording(args.recording, cfg)
    np.savez(args.rows_out, **rows)
    n = len(rows["timestamp"])
    lag_ms = (rows["ready_log_ns"] - rows["t_ns"]) * 1e-6
    print(
        f"{args.rows_out}: {n} rows from {args.recording} in {time.perf_counter() - t0:.1f} s; "
        f"row ready after its grid time: median {np.median(lag_ms):.1f} ms, max {np.max(lag_ms):.1f} ms (log time)"
    )
    return rows
