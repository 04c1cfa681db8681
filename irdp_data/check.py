"""Check datasets or recordings for what spoils training data, for scripts and CI.

  irdp-data check lab.zarr                      # every episode of a dataset
  irdp-data check run1.mcap bags/run3/ --json   # recordings: ingested into a temporary dataset first
  irdp-data check ft_only.bag --no-camera       # a force-only recording

Fails (exit 1): a wrench that is all zero or has a constant channel (a dead sensor or field), a
channel held at its extreme (a saturated sensor), a force at rest above ACP's f_min while the
robot stands still (bias or tool weight: the virtual target is off in free space), and the same
demonstration stored twice under different file hashes (e.g. the same demo in two formats: it
leaks across a train/validation split). Warnings (exit 0 unless --strict): repeated, reordered or
outlying stamps, gaps, stamp jitter, grid rows that repeat a camera frame, a camera slower than
the grid, idle stretches, an image squashed from another aspect ratio. An input that cannot be
read exits 2 with its one line. A recording is checked as `irdp-data ingest` would store it (the
default configuration). Saturation is judged on the wrench at its recorded rate where a dataset
keeps it (`ingest --keep-raw-wrench`), else on the 10 Hz rows.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data import quality
from irdp_data.compliance import StiffnessParams
from irdp_data.errors import IrdpError

__all__ = ["HELP", "add_arguments", "run", "check_dataset", "check_recordings"]

HELP = "quality report of datasets or recordings: dead, saturated or biased force, stamps, frames, duplicates"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="datasets (.zarr folders) or recordings")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout instead of the text report")
    p.add_argument("--strict", action="store_true", help="warnings fail too (exit 1)")
    g = p.add_argument_group("recordings (as irdp-data ingest takes them)")
    g.add_argument("--config", metavar="FILE", help="an ingest YAML/TOML config for the recordings (the flags win)")
    g.add_argument("--no-camera", action="store_true", help="force-only recordings")
    g.add_argument("--camera-topic", help="camera topic when there are several")
    g.add_argument("--wrench-topic", help="WrenchStamped topic when there are several")
    g.add_argument("--pose-topic", help="pose topic when there are several")


def run(args: argparse.Namespace) -> int:
    datasets = [p for p in args.inputs if _is_dataset(p)]
    recordings = [p for p in args.inputs if not _is_dataset(p)]
    reports = [check_dataset(p) for p in datasets]
    if recordings:
        reports += check_recordings(recordings, _recording_config(args))
    findings = [f for r in reports for f in r["findings"]]
    fails = sum(f["level"] == "fail" for f in findings)
    warns = len(findings) - fails
    if args.json:
        print(json.dumps({"inputs": reports, "fail": fails, "warn": warns}, indent=1))
    else:
        _print_text(reports, fails, warns)
    return 1 if fails or (args.strict and warns) else 0


def _is_dataset(path: str) -> bool:
    return (Path(path) / "zarr.json").is_file()


def _recording_config(args: argparse.Namespace) -> Any:
    from irdp_data.config import load_config, read_config_file
    from irdp_data.ingest_config import IngestConfig

    data = read_config_file(args.config) if args.config else {}
    data.update({k: getattr(args, k) for k in ("camera_topic", "wrench_topic", "pose_topic") if getattr(args, k)})
    if args.no_camera:
        data["no_camera"] = True
    return load_config(IngestConfig, None, data)


def check_dataset(path: str | Path, sources: list[str] | None = None) -> dict[str, Any]:
    """Every episode of the dataset at `path`; `sources` names each episode's input instead of
    the dataset (a recording checked through a temporary dataset)."""
    from irdp_data.raw_wrench import episode_raw_wrench
    from irdp_data.store import open_dataset

    ds = open_dataset(path)
    params = StiffnessParams(**ds.attrs.get("stiffness_params", {}))
    stored_hw = tuple(ds.arrays["camera0_rgb"].shape[1:3]) if "camera0_rgb" in ds.arrays else None
    findings: list[quality.Finding] = []
    seen: dict[str, tuple[int, str]] = {}
    for i in range(ds.n_episodes):
        ep = ds.episode(i, ["timestamp", "tcp_pos", "tcp_quat", "wrench_tcp"])
        info = ds.episode_info(i)
        findings += _episode_findings(ep, info, episode_raw_wrench(ds, i), params, stored_hw, i)
        findings += _duplicate(seen, quality.content_digest(ep), info.get("sha256", ""), i)
    if sources is not None:
        return {
            "path": ", ".join(sources),
            "kind": "recording",
            "episodes": ds.n_episodes,
            "findings": _as_dicts(findings, sources),
        }
    return {"path": str(path), "kind": "dataset", "episodes": ds.n_episodes, "findings": _as_dicts(findings)}


def _episode_findings(
    ep: dict[str, np.ndarray],
    info: dict[str, Any],
    raw: tuple[np.ndarray, np.ndarray] | None,
    params: StiffnessParams,
    stored_hw: tuple[int, int] | None,
    i: int,
) -> list[quality.Finding]:
    t_ns = np.round(np.asarray(ep["timestamp"], np.float64) * 1e9).astype(np.int64)
    pose = (t_ns, ep["tcp_pos"], ep["tcp_quat"])
    wrench_t_ns, wrench = (t_ns, ep["wrench_tcp"]) if raw is None else (np.round(raw[0] * 1e9).astype(np.int64), raw[1])
    sync = info.get("sync_report", {})
    return [
        *quality.dead_channels(wrench, i),
        *quality.saturation(wrench_t_ns, wrench, i),
        *quality.rest_force_finding(*pose, ep["wrench_tcp"], params, i),
        *quality.idle_stretches(*pose, ep["wrench_tcp"], params, i),
        *quality.stream_timing(sync, i),
        *quality.camera_frames(sync, i),
        *quality.squashed_image(info.get("camera_wh"), stored_hw, i),
    ]


def _duplicate(seen: dict[str, tuple[int, str]], digest: str, sha256: str, i: int) -> list[quality.Finding]:
    if digest not in seen:
        seen[digest] = (i, sha256)
        return []
    first, first_sha = seen[digest]
    if first_sha == sha256:
        return []
    msg = f"holds the same poses and wrenches as episode {first} from another file (sha256 {sha256[:12]} vs {first_sha[:12]})"
    return [quality.Finding("duplicate", "fail", msg, i)]


def check_recordings(paths: list[str], cfg: Any) -> list[dict[str, Any]]:
    """Each recording ingested (as `irdp-data ingest` would store it) into one temporary dataset,
    then checked like a dataset; a recording that cannot be read raises its IrdpError."""
    from irdp_data.ingest.batch import ingest_files

    with tempfile.TemporaryDirectory(prefix="irdp-check-") as tmp:
        out = Path(tmp) / "check.zarr"
        with contextlib.redirect_stdout(sys.stderr):  # the ingest's lines are not the report
            reports = ingest_files(paths, out, cfg, progress=False)
        sources = [r.source for r in reports if r.status == "ingested"]
        if not sources:
            raise IrdpError(f"{', '.join(paths)}: nothing to check (every recording was skipped)")
        report = check_dataset(out, sources)
    return [report]


def _as_dicts(findings: list[quality.Finding], sources: list[str] | None = None) -> list[dict[str, Any]]:
    out = []
    for f in findings:
        d = f.as_dict()
        if sources is not None and f.episode is not None:
            d["source"] = sources[f.episode]
        out.append(d)
    return out


def _print_text(reports: list[dict[str, Any]], fails: int, warns: int) -> None:
    for r in reports:
        n_fail = sum(f["level"] == "fail" for f in r["findings"])
        print(
            f"{r['path']}: {r['episodes']} episode(s), {n_fail} failed check(s), {len(r['findings']) - n_fail} warning(s)"
        )
        for f in r["findings"]:
            where = f.get("source") or (f"episode {f['episode']}" if f["episode"] is not None else "")
            print(f"  {'FAIL' if f['level'] == 'fail' else 'warn'} {f['check']}: {where}: {f['message']}")
    print(f"{'FAILED' if fails else 'ok'}: {fails} failed check(s), {warns} warning(s)")
