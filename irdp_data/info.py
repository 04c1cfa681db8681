"""Summary of a dataset: episodes, lengths, rates, value ranges per key, provenance.

  irdp-data info flip.zarr
  irdp-data info flip.zarr --json > flip.json

Only committed episodes are described (a write in progress is invisible). Value ranges are the
per-column minimum and maximum over all committed rows; images are described by shape only.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["HELP", "add_arguments", "run", "describe_dataset", "format_summary", "task_counts"]

HELP = "summary of a dataset: episodes, lengths, rates, value ranges, provenance"


def describe_dataset(path: str | Path) -> dict[str, Any]:
    """A JSON-safe description of the dataset at `path` (what `info --json` prints)."""
    from irdp_data.store import open_dataset

    ds = open_dataset(path)
    n = ds.n_steps
    cfg = ds.attrs.get("ingest_config", {})
    keys: dict[str, Any] = {}
    for key in ds.keys:
        arr = ds.arrays[key]
        entry: dict[str, Any] = {"shape": [n, *arr.shape[1:]], "dtype": str(arr.dtype), "chunks": list(arr.chunks)}
        if arr.ndim <= 2 and n:
            values = np.asarray(arr[:n], dtype=np.float64).reshape(n, -1)
            entry["min"] = values.min(axis=0).tolist()
            entry["max"] = values.max(axis=0).tolist()
        keys[key] = entry
    episodes = []
    starts = np.concatenate([[0], ds.episode_ends[:-1]]).astype(int)
    timestamps = np.asarray(ds.arrays["timestamp"][:n]) if "timestamp" in ds.arrays and n else np.zeros(0)
    rest_of = _rest_forces(ds, starts, timestamps)
    for i, (start, length) in enumerate(zip(starts, ds.episode_lengths)):
        prov = ds.episode_info(i)
        t = timestamps[start : start + length]
        episodes.append(
            {
                "index": i,
                "steps": int(length),
                "duration_s": float(t[-1] - t[0]) if len(t) > 1 else 0.0,
                "start_time_s": float(t[0]) if len(t) else None,
                "source": prov.get("source"),
                "sha256": prov.get("sha256"),
                "format": prov.get("format"),
                "topics": prov.get("topics", {}),
                "rates_hz": prov.get("rates_hz", {}),
                "task": prov.get("task"),
                "success": prov.get("success"),
                "tags": prov.get("tags", []),
                "segment": prov.get("segment"),
                "warnings": prov.get("warnings", []),
                "salvaged": bool(prov.get("salvaged", False)),
                "lost": prov.get("lost", []),
                "sync_report": prov.get("sync_report", {}),
                "wrench_frame_id": (prov.get("wrench") or {}).get("frame_id"),
                "rest_force": rest_of(i),
            }
        )
    return {
        "path": str(ds.path),
        "format_version": ds.attrs.get("irdp_format_version"),
        "n_episodes": ds.n_episodes,
        "n_steps": n,
        "rate_hz": cfg.get("rate_hz"),
        "ingest_config": cfg,
        "stiffness_params": ds.attrs.get("stiffness_params"),
        "tasks": task_counts(ds.attrs.get("episodes", [])[: ds.n_episodes]),
        "history": ds.attrs.get("history", []),
        "keys": keys,
        "episodes": episodes,
    }


def _rest_forces(ds: Any, starts: np.ndarray, timestamps: np.ndarray) -> Any:
    """index -> the episode's force at rest from its stored rows (irdp_data/rest_force.py), or None."""
    from irdp_data.compliance import StiffnessParams
    from irdp_data.rest_force import force_at_rest, rest_warning

    if not {"tcp_pos", "tcp_quat", "wrench_world"} <= set(ds.arrays) or not len(timestamps):
        return lambda i: None
    n = ds.n_steps
    pos, quat, force = (np.asarray(ds.arrays[k][:n], np.float64) for k in ("tcp_pos", "tcp_quat", "wrench_world"))
    params = StiffnessParams(**(ds.attrs.get("stiffness_params") or {}))
    t_ns = np.round(timestamps * 1e9).astype(np.int64)

    def one(i: int) -> dict[str, Any]:
        sl = slice(int(starts[i]), int(starts[i] + ds.episode_lengths[i]))
        rest = force_at_rest(t_ns[sl], pos[sl], quat[sl], force[sl, :3], params=params)
        found = rest.force_n == rest.force_n  # not NaN
        return {
            "force_n": rest.force_n if found else None,
            "rest_s": rest.rest_s,
            "vt_error_m": rest.vt_error_m if found else None,
            "warning": rest_warning(rest),
        }

    return one


def task_counts(episodes: list[dict[str, Any]]) -> dict[str, int]:
    """Episodes per task label ("" for episodes without one), in first-seen order."""
    counts: dict[str, int] = {}
    for prov in episodes:
        task = prov.get("task") or ""
        counts[task] = counts.get(task, 0) + 1
    return counts


def _fmt_labels(ep: dict[str, Any]) -> str:
    success = {True: "success", False: "FAILED", None: "success ?"}[ep["success"]]
    parts = [f"task {ep['task'] or '?'}", success]
    if ep["tags"]:
        parts.append("tags " + ",".join(ep["tags"]))
    if ep["salvaged"]:
        parts.append("SALVAGED")
    if ep.get("segment"):
        seg = ep["segment"]
        parts.append(f"segment {seg['index'] + 1}/{seg['of']}" + (f" ({seg['by']})" if seg.get("by") else ""))
    return "  ".join(parts)


def _fmt_range(key: str, entry: dict[str, Any]) -> str:
    if "min" not in entry:
        return ""
    spec = ".3f" if key == "timestamp" else ".4g"  # epoch seconds need their decimals
    pairs = [f"[{lo:{spec}}, {hi:{spec}}]" for lo, hi in zip(entry["min"], entry["max"])]
    return " ".join(pairs)


def format_summary(d: dict[str, Any]) -> str:
    """The human-readable text of `describe_dataset`'s result."""
    rate = d["rate_hz"]
    secs = f" ({d['n_steps'] / rate:.1f} s at {rate:g} Hz)" if rate else ""
    lines = [f"{d['path']}: {d['n_episodes']} episodes, {d['n_steps']} steps{secs}, format {d['format_version']}"]
    if d["stiffness_params"]:
        lines.append("stiffness: " + ", ".join(f"{k}={v:g}" for k, v in d["stiffness_params"].items()))
    if d["tasks"]:
        lines.append("tasks: " + ", ".join(f"{t or '(none)'} ({n})" for t, n in d["tasks"].items()))
    lines.append("keys:")
    width = max((len(k) for k in d["keys"]), default=0)
    for key, e in d["keys"].items():
        shape = "x".join(str(s) for s in e["shape"])
        lines.append(f"  {key:<{width}}  {shape:<16} {e['dtype']:<8} {_fmt_range(key, e)}")
    lines.append("episodes:")
    for ep in d["episodes"]:
        rates = ", ".join(f"{k} {v:g} Hz" for k, v in ep["rates_hz"].items())
        warn = f", {len(ep['warnings'])} warning(s)" if ep["warnings"] else ""
        sha = (ep["sha256"] or "")[:12]
        lines.append(
            f"  {ep['index']:>3}  {ep['steps']:>6} steps  {ep['duration_s']:8.1f} s  {ep['format'] or '?':<12} "
            f"{ep['source']}  sha256 {sha}  [{rates}]{warn}"
        )
        lines.append(f"         {_fmt_labels(ep)}")
        for kind, topic in ep["topics"].items():
            lines.append(f"         {kind}: {topic}")
        for lost in ep["lost"] if ep["salvaged"] else []:
            lines.append(f"         salvaged: {lost}")
        rest = ep["rest_force"]
        if rest and rest["force_n"] is not None:
            lines.append(
                f"         force at rest {rest['force_n']:.2f} N over {rest['rest_s']:.1f} s still "
                f"(virtual target {rest['vt_error_m'] * 1e3:.1f} mm off); wrench frame {ep['wrench_frame_id']!r}"
            )
        if rest and rest["warning"]:
            lines.append(f"         warning: {rest['warning']}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DATASET", help="a Zarr dataset written by `irdp-data ingest`")
    p.add_argument(
        "--json",
        action="store_true",
        help="print everything as JSON: per episode source, sha256, task, success, tags, steps, salvaged, sync report",
    )


def run(args: argparse.Namespace) -> int:
    d = describe_dataset(args.dataset)
    print(json.dumps(d, indent=1) if args.json else format_summary(d))
    return 0
