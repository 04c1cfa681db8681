"""Recordings to a synchronized Zarr dataset, one episode per input.

  irdp-data ingest demos/*.mcap bags/run3/ old/run1.bag --out flip.zarr
  irdp-data ingest demos/ --task box_flip --tag day3 --out flip.zarr
  irdp-data ingest forces.bag --no-camera --wrench-topic /netft_data --out push.zarr
  irdp-data ingest run.mcap --config ingest.yaml --rate 20 --out run.zarr

Inputs are bare .mcap files, ROS 2 bag directories (sqlite3 or mcap storage) and ROS 1 .bag
files; a folder stands for every recording inside it (recursively, sorted; other files such as
the recorder's summary.json are passed over with a note). With one topic of each kind (camera,
wrench, pose) the topics are found by message type; among several pose topics, names that say "cmd", "command", "desired", "target" or "goal" are
commands, not measurements, and are passed over. Otherwise choose with the topic flags.

Synchronization uses header stamps only: a grid at --rate from the first instant all streams
have data to the last; pose linear + slerp, wrench linear (or a causal mean, --wrench-mean),
camera the newest frame at or before the grid time. The wrench is rotated into the world frame
with the TCP orientation at the same instant, then the adaptive stiffness and virtual target are
computed (paper Sec. III-C). A wrist sensor's reading is corrected first (--ft-calibration,
--wrench-bias auto) and moved to the TCP (--sensor-offset, or TF; docs/sensor.md). Frames of
another size than the dataset's are resized to it (said once per recording). Each episode is committed whole or not at all; a source already in
the dataset (same sha256) is skipped. Every option can live in a YAML/TOML --config file; flags
override it; the resolved configuration is stored in the dataset.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import logging
import sys
import time
from collections.abc import Iterator

from irdp_data.config import add_config_options, deep_merge, load_config, read_config_file, set_overrides
from irdp_data.errors import ConfigError, MissingStreamError
from irdp_data.ingest.batch import ingest_files
from irdp_data.ingest.inputs import expand_inputs
from irdp_data.ingest_config import IngestConfig, parse_image_size
from irdp_data.labels import parse_success

__all__ = ["HELP", "add_arguments", "add_sensor_flags", "parse_floats", "resolve_config", "run"]

logger = logging.getLogger(__name__)

HELP = "recordings (.mcap, ROS 2 bag dirs, ROS 1 .bag) -> synchronized Zarr dataset, one episode each"

_STIFFNESS_FLAGS = ("f_min_n", "f_max_n", "k_min_n_per_m", "k_max_n_per_m", "k_high_n_per_m")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "inputs",
        nargs="+",
        metavar="RECORDING",
        help=".mcap file, ROS 2 bag directory, ROS 1 .bag, a folder of them (recursive, sorted) or a quoted glob",
    )
    p.add_argument("--out", "-o", required=True, metavar="DATASET", help="Zarr dataset to create or append to")
    add_config_options(p, "IngestConfig's fields, stiffness in a section `stiffness:`")
    _add_streams_and_sync(p)
    _add_values(p)
    add_sensor_flags(p)
    _add_labels_and_segments(p)
    _add_batch(p)


def _add_streams_and_sync(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("streams")
    g.add_argument("--camera-topic", help="camera topic (CompressedImage or Image) when there are several")
    g.add_argument("--wrench-topic", help="WrenchStamped topic when there are several")
    g.add_argument("--pose-topic", help="PoseStamped / TransformStamped / /tf topic when there are several")
    g.add_argument("--pose-child-frame", help="with a /tf pose topic: the TCP's child_frame_id")
    g.add_argument("--pose-parent-frame", help="with /tf: the world/base frame (default: the root of the TF tree)")
    g.add_argument(
        "--no-camera",
        action="store_true",
        default=None,
        help="force-only recording: store no images (default: as the dataset; images for a new one)",
    )
    g = p.add_argument_group("synchronization")
    g.add_argument(
        "--rate", dest="rate_hz", type=float, help="grid rate in Hz (default: the dataset's; 10 for a new one)"
    )
    g.add_argument(
        "--camera-offset", dest="camera_offset_s", type=float, metavar="S", help="seconds added to camera stamps"
    )
    g.add_argument(
        "--wrench-offset", dest="wrench_offset_s", type=float, metavar="S", help="seconds added to wrench stamps"
    )
    g.add_argument("--pose-offset", dest="pose_offset_s", type=float, metavar="S", help="seconds added to pose stamps")
    g.add_argument(
        "--wrench-mean",
        dest="wrench_mean_s",
        type=float,
        metavar="S",
        help="causal mean window over the wrench (default 0: plain interpolation)",
    )
    g.add_argument(
        "--max-gap",
        dest="max_gap_s",
        type=float,
        metavar="S",
        help="refuse a stream whose stamps jump by more than this (default 0.5)",
    )
    g.add_argument(
        "--reorder-window",
        dest="reorder_window_s",
        type=float,
        metavar="S",
        help="put stamps arriving up to this late back in order (default 0.1)",
    )


def _add_values(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("values")
    g.add_argument("--image-size", metavar="WxH", help="resize stored images, e.g. 320x240 (default: as recorded)")
    g.add_argument(
        "--jpeg-scaled-decode",
        action="store_true",
        default=None,
        help="when the stored size (--image-size, or the dataset's) is at most half the camera's: "
        "decode JPEGs at 1/2, 1/4 or 1/8 size in the decoder, then area-resize (1.3-3.5x cheaper "
        "decoding; pixels differ from a full decode + resize by under a grey level on average, "
        "docs/ingest.md). Every episode of a dataset must agree (default: as the dataset was "
        "ingested; on for a new dataset, off for one from before this option)",
    )
    g.add_argument(
        "--no-jpeg-scaled-decode",
        dest="jpeg_scaled_decode",
        action="store_false",
        default=None,
        help="decode every JPEG in full, then area-resize (the pixels of datasets ingested before "
        "the scaled decoding was the default)",
    )
    g.add_argument(
        "--wrench-sign",
        type=int,
        choices=(1, -1),
        help="-1 for sensors that report the force the robot applies (stored: force on the TCP)",
    )
    g.add_argument(
        "--wrench-frame",
        choices=("tcp", "world"),
        help="frame the sensor reports in (default: tcp, the sensor's own frame; FrankaState: K_F_ext_hat_K)",
    )
    g.add_argument(
        "--keep-raw-wrench",
        action="store_true",
        default=None,
        help="also keep the wrench at its recorded rate (TCP frame, sign applied) in raw/wrench_tcp "
        "with its stamps in raw/wrench_t, for a fast loop faster than the grid",
    )
    g.add_argument(
        "--f-min", dest="f_min_n", type=float, help="adaptive stiffness: force [N] below which k = k_max (0.5)"
    )
    g.add_argument("--f-max", dest="f_max_n", type=float, help="force [N] above which k = k_min (5)")
    g.add_argument("--k-min", dest="k_min_n_per_m", type=float, help="lowest stiffness [N/m] (200)")
    g.add_argument("--k-max", dest="k_max_n_per_m", type=float, help="highest stiffness [N/m] (10000)")
    g.add_argument("--k-high", dest="k_high_n_per_m", type=float, help="stiffness across the force [N/m] (10000)")


def add_sensor_flags(p: argparse.ArgumentParser, calibration: bool = True) -> None:
    """The wrist sensor's correction (docs/sensor.md); `calibrate-ft` takes the mount flags alone."""
    g = p.add_argument_group("wrist sensor (docs/sensor.md): corrected before the world rotation and ACP")
    if calibration:
        g.add_argument(
            "--ft-calibration",
            metavar="FT.yaml",
            help="subtract this sensor bias and tool weight (irdp-data calibrate-ft writes it)",
        )
        g.add_argument(
            "--wrench-bias",
            choices=("auto",),
            help="auto: the mean reading over the first still stretch (in the first 5 s) is the bias "
            "(the robot held still, touching nothing, before the demonstration)",
        )
    g.add_argument(
        "--sensor-offset",
        metavar="X,Y,Z[,QX,QY,QZ,QW]",
        help="the TCP in the sensor frame [m] (default: from TF between the wrench's frame_id and --tcp-frame); "
        "the torque is moved to the TCP",
    )
    g.add_argument("--tcp-frame", help="the TCP's TF frame (default: --pose-child-frame, a TransformStamped's child)")


def parse_floats(text: str, flag: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"{flag}: expected comma-separated numbers, got {text!r}") from None


def _add_batch(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("batch")
    g.add_argument(
        "--jobs",
        "-j",
        type=int,
        help="files ingested in parallel processes, at most one per file and per core (default 1)",
    )
    g.add_argument(
        "--ray",
        nargs="?",
        const="local",
        metavar="ADDRESS",
        help="files as tasks on a Ray cluster: alone, start one on this machine (all its CPUs); "
        "with ADDRESS (host:6379, auto) join that cluster, whose nodes must share the inputs' and "
        "--out's filesystem at the same path. Overrides --jobs. Needs pip install 'irdp[cluster]'",
    )
    g.add_argument("--decode-threads", type=int, help="image decoding threads per file (default 2)")
    g.add_argument(
        "--skip-bad", action="store_true", default=None, help="carry on past bad files, report them at the end"
    )
    g.add_argument(
        "--salvage",
        action="store_true",
        default=None,
        help="keep what can be read of a truncated or damaged recording (default: refuse it); the "
        "episode is marked salvaged, with what was lost, in its provenance (irdp-data info)",
    )
    g.add_argument("--no-progress", action="store_true", help="no progress bars")


def _add_labels_and_segments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("labels (default: from the recording's metadata, e.g. the sim's irdp_sim record)")
    g.add_argument(
        "--task", help="task label of every episode of this ingest, e.g. box_flip (overrides the recording's)"
    )
    g.add_argument("--success", choices=("true", "false"), help="success label (overrides the recording's)")
    g.add_argument(
        "--tag",
        dest="tags",
        action="append",
        metavar="TAG",
        help="free tag added to every episode (repeatable), e.g. --tag k_low --tag day3",
    )
    g = p.add_argument_group("segments (several demos in one recording; each becomes an episode)")
    g.add_argument(
        "--split-on-gap",
        dest="split_on_gap_s",
        type=float,
        metavar="S",
        help="cut the recording where the pose stream pauses for more than S seconds",
    )
    g.add_argument(
        "--split-topic",
        metavar="TOPIC",
        help="std_msgs/Bool or sensor_msgs/Joy topic: an episode from each press (True) to its release",
    )
    g.add_argument(
        "--trim-static",
        action="store_true",
        default=None,
        help="drop the still start and end of each episode: rows where the TCP moves slower than "
        "--trim-speed and the force is below --trim-force",
    )
    g.add_argument(
        "--trim-speed",
        dest="trim_speed_m_s",
        type=float,
        metavar="M_S",
        help="still below this TCP speed [m/s] (default 0.01)",
    )
    g.add_argument(
        "--trim-force",
        dest="trim_force_n",
        type=float,
        metavar="N",
        help="untouched below this |force| [N] (default 1.0)",
    )


def resolve_config(args: argparse.Namespace) -> IngestConfig:
    """The config file's values, then --set, then the flags the user gave (stiffness keys merged)."""
    data = read_config_file(args.config) if args.config else {}
    data = deep_merge(data, set_overrides(getattr(args, "set", [])))
    fields = {f.name for f in dataclasses.fields(IngestConfig)}
    for name in fields - {"stiffness", "image_size", "success", "tags", "ft_calibration", "sensor_offset"}:
        value = getattr(args, name, None)
        if value is not None:
            data[name] = value
    if getattr(args, "success", None) is not None:
        data["success"] = parse_success(args.success)
    if getattr(args, "tags", None):
        data["tags"] = [*data.get("tags", []), *args.tags]
    if args.image_size is not None:
        data["image_size"] = parse_image_size(args.image_size)
    elif isinstance(data.get("image_size"), str):
        data["image_size"] = parse_image_size(data["image_size"])
    if getattr(args, "ft_calibration", None):
        from irdp_data.ft_file import read_ft_file

        data.update(read_ft_file(args.ft_calibration))  # its sensor_offset, unless the flag gives one
    if getattr(args, "sensor_offset", None):
        data["sensor_offset"] = parse_floats(args.sensor_offset, "--sensor-offset")
    stiffness = {k: getattr(args, k) for k in _STIFFNESS_FLAGS if getattr(args, k) is not None}
    if stiffness:
        data["stiffness"] = {**data.get("stiffness", {}), **stiffness}
    return load_config(IngestConfig, None, data)


@contextlib.contextmanager
def _fewer_collections() -> Iterator[None]:
    """The cyclic garbage collector, within: the objects of the imports (zarr's among them)
    frozen, not traversed by every full pass, and a young-generation pass every 5000 allocations
    instead of 700. The ingest allocates small acyclic objects by the hundred thousand (records,
    samples): without this the collector's passes took about a tenth of a full-size ingest's CPU
    time (benchmarks/ingest.py, 1-minute recording: 3.9 CPU s, 3.5 s with it). Restored after."""
    threshold = gc.get_threshold()
    gc.freeze()
    gc.set_threshold(max(threshold[0], 5000), *threshold[1:])
    try:
        yield
    finally:
        gc.set_threshold(*threshold)
        gc.unfreeze()


def run(args: argparse.Namespace) -> int:
    cfg = resolve_config(args)
    t0 = time.perf_counter()
    inputs, notes = expand_inputs(args.inputs)
    for note in notes:
        logger.info("note: %s", note)
    if not inputs:
        raise MissingStreamError("no recordings found", file=" ".join(args.inputs))
    with _fewer_collections():
        reports = ingest_files(
            inputs, args.out, cfg, progress=not args.no_progress and sys.stderr.isatty(), ray=args.ray
        )
    counts = {s: sum(r.status == s for r in reports) for s in ("ingested", "skipped", "failed")}
    steps = sum(r.n_steps for r in reports)
    print(
        f"{args.out}: {counts['ingested']} ingested ({steps} steps), {counts['skipped']} skipped, "
        f"{counts['failed']} failed in {time.perf_counter() - t0:.1f} s"
    )
    failed = [r for r in reports if r.status == "failed"]
    for r in failed:
        logger.error("  failed: %s", r.message)
    return 1 if failed else 0
