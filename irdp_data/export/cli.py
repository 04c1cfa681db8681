"""Export a dataset to another codebase's format.

  irdp-data export flip.zarr --format dp --out flip_dp.zarr
  irdp-data export flip.zarr --format lerobot --out flip_lerobot --repo-id me/flip --task "flip the box"

dp: diffusion_policy's ReplayBuffer in Zarr format 2 (zarr 2.x opens it): every array of the
dataset under data/ with its irdp key, plus data/action, and meta/episode_ends.
lerobot: a LeRobotDataset v3.0 directory (parquet tables, MP4 video per camera).
Both add `action` = the TCP pose [x, y, z, qx, qy, qz, qw] at the next row of the same episode
(the last row repeats its own). docs/export.md has the key mapping.
"""

from __future__ import annotations

import argparse
import sys

from irdp_data.errors import DatasetError

__all__ = ["HELP", "add_arguments", "run"]

HELP = "export a dataset as a diffusion_policy Zarr (format 2) or a LeRobot v3.0 dataset"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DATASET", help="a Zarr dataset written by `irdp-data ingest`")
    p.add_argument(
        "--format",
        required=True,
        choices=("dp", "lerobot"),
        help="dp: diffusion_policy ReplayBuffer Zarr v2; lerobot: LeRobotDataset v3.0 folder",
    )
    p.add_argument(
        "--out", "-o", required=True, metavar="PATH", help="output Zarr (dp) or folder (lerobot); must not exist"
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace an existing --out (only once the export succeeded)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    g = p.add_argument_group("lerobot")
    g.add_argument("--repo-id", help="dataset name recorded in meta/irdp.json (default: local/<dataset name>)")
    g.add_argument(
        "--fps", type=int, help="frame rate [Hz]; must equal the dataset's grid rate (default: that rate, 10)"
    )
    g.add_argument("--task", help="task string for episodes whose provenance has no task label (default: dataset name)")
    g.add_argument(
        "--vcodec", default="h264", help="FFmpeg video encoder (default h264; libsvtav1 is LeRobot's own default)"
    )
    g.add_argument("--crf", type=int, default=18, help="encoder quality, lower is closer to the source (default 18)")
    g.add_argument("--robot-type", help="robot_type written to meta/info.json (default: none)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    if not Path(args.dataset).exists():
        raise DatasetError(f"{args.dataset}: no such dataset")
    progress = not args.no_progress and sys.stderr.isatty()
    if args.format == "dp":
        from irdp_data.export.dp import export_dp

        out = export_dp(args.dataset, args.out, overwrite=args.overwrite, progress=progress)
    else:
        from irdp_data.export.lerobot import LerobotExportConfig, export_lerobot

        cfg = LerobotExportConfig(
            repo_id=args.repo_id,
            fps=args.fps,
            task=args.task,
            vcodec=args.vcodec,
            crf=args.crf,
            robot_type=args.robot_type,
        )
        out = export_lerobot(args.dataset, args.out, cfg, overwrite=args.overwrite, progress=progress)
    print(f"{args.dataset}: exported as {args.format} to {out}")
    return 0
