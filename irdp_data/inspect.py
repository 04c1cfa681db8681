"""Describe recordings before ingesting them.

For each file: its format and duration; every topic with its message type, count, connections
and rate (from header stamps where the type has a header, else from log times); stamp problems
(repeated or backwards stamps, gaps longer than --gap-factor times the median period, the
offset between header stamp and log time); and which topics `irdp-data ingest` would take as
camera, wrench and pose, or what is missing or ambiguous.

  irdp-data inspect demo.mcap bags/run3/ old/run1.bag
  irdp-data inspect --json demo.mcap > demo.json
  irdp-data inspect --no-stamps big.mcap      # counts only, without reading every message

Exit status 2 when a file cannot be read at all (the others are still described).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from array import array
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.errors import IrdpError

__all__ = ["HELP", "add_arguments", "run", "describe", "format_description", "stamp_stats"]

HELP = "describe recordings: topics, types, counts, rates, stamp problems, stream candidates"

_MAX_FRAMES = 12  # frame ids / TF pairs listed per topic
_FEW = 10  # candidates with fewer messages are flagged as too short


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "paths", nargs="+", metavar="PATH", help="recordings: .mcap files, ROS 2 bag directories, ROS 1 .bag files"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON document (a list, one object per file)")
    parser.add_argument(
        "--gap-factor",
        type=float,
        default=5.0,
        metavar="K",
        help="report a gap where consecutive stamps are more than K x the median period apart (default 5)",
    )
    parser.add_argument(
        "--no-stamps",
        action="store_true",
        help="skip reading the messages: no rates or stamp problems, only what the index says",
    )


def stamp_stats(stamps_ns: np.ndarray, gap_factor: float = 5.0) -> dict[str, Any]:
    """Rate and problems of one stream of stamps (in arrival order).

    rate_hz is 1 / the median positive period (robust to gaps and repeats); mean_rate_hz is
    (n-1) / span.
    """
    n = int(stamps_ns.size)
    out: dict[str, Any] = {
        "first_s": None,
        "last_s": None,
        "rate_hz": None,
        "mean_rate_hz": None,
        "repeated": 0,
        "backwards": 0,
        "gaps": 0,
        "max_gap_s": None,
        "jitter_ms": None,
    }
    if n == 0:
        return out
    out["first_s"] = float(stamps_ns[0]) / 1e9
    out["last_s"] = float(stamps_ns[-1]) / 1e9
    if n < 2:
        return out
    dt = np.diff(stamps_ns.astype(np.int64))
    out["repeated"] = n - int(np.unique(stamps_ns).size)  # stamps seen before, anywhere in the stream
    out["backwards"] = int(np.count_nonzero(dt < 0))
    positive = dt[dt > 0]
    if positive.size:
        median = float(np.median(positive))
        out["rate_hz"] = 1e9 / median
        span = float(stamps_ns.max() - stamps_ns.min())
        out["mean_rate_hz"] = (n - 1) * 1e9 / span if span > 0 else None
        gaps = positive[positive > gap_factor * median]
        out["gaps"] = int(gaps.size)
        out["max_gap_s"] = float(positive.max()) / 1e9
        out["jitter_ms"] = float(np.std(positive)) / 1e6
    return out


def _int64s() -> array:
    return array("q")  # 8 bytes a stamp, not a Python int each


@dataclass
class _TopicScan:
    header_ns: array = field(default_factory=_int64s)
    log_ns: array = field(default_factory=_int64s)
    headerless: bool = False
    frame_ids: dict[str, None] = field(default_factory=dict)  # insertion-ordered set
    tf_pairs: dict[str, None] = field(default_factory=dict)
    decode_errors: int = 0
    first_error: str | None = None
    image: str | None = None
    rest: dict[str, list[tuple[float, ...]]] | None = None  # kind -> stamped values, for the force at rest


def _scan_messages(rec: Any, scans: dict[str, _TopicScan], total: int) -> None:
    from tqdm import tqdm

    from irdp_data.images import decode_image
    from irdp_data.messages import has_header, stamp_ns, tf_transforms

    decodable = {t.name for t in rec.topics if t.decodable}
    with tqdm(total=total, unit="msg", desc=rec.path.name, leave=False, disable=None, file=sys.stderr) as bar:
        for i, raw in enumerate(rec.raw_messages(list(scans))):
            if i % 4096 == 0 and i:
                bar.update(4096)
            s = scans[raw.topic]
            s.log_ns.append(raw.log_t_ns)
            if raw.topic not in decodable:
                continue
            try:
                msg = rec.decode(raw).msg
            except IrdpError as err:
                s.decode_errors += 1
                s.first_error = s.first_error or str(err)
                continue
            if s.rest is not None and has_header(msg):
                _take_rest(s.rest, msg)
            if has_header(msg):
                s.header_ns.append(stamp_ns(msg))
                if len(s.frame_ids) < _MAX_FRAMES:
                    s.frame_ids[str(msg.header.frame_id)] = None
            else:
                s.headerless = True
            if raw.msgtype == "tf2_msgs/msg/TFMessage" and len(s.tf_pairs) < _MAX_FRAMES:
                for parent, child, _ in tf_transforms(msg):
                    s.tf_pairs[f"{parent} -> {child}"] = None
            if s.image is None and raw.msgtype in ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image"):
                try:
                    h, w = decode_image(msg).shape[:2]
                    kind = getattr(msg, "format", None) or getattr(msg, "encoding", "")
                    s.image = f"{kind} {w}x{h}"
                except IrdpError as err:
                    s.image = f"undecodable: {err.reason}"


def _take_rest(rest: dict[str, list[tuple[float, ...]]], msg: Any) -> None:
    from irdp_data.messages import pose7, stamp_ns, wrench6

    t = stamp_ns(msg)
    if "wrench" in rest:
        rest["wrench"].append((t, *wrench6(msg)[:3]))
    if "pose" in rest:
        pos, quat = pose7(msg)
        rest["pose"].append((t, *pos, *quat))


def _rest_topics(streams: dict[str, Any], scans: dict[str, _TopicScan], rec: Any) -> None:
    """Ask the scan for the wrench and pose samples of the streams an ingest would take (a /tf pose: none)."""
    verdict = streams["ingest"]["--no-camera"]
    msgtypes = {t.name: t.msgtype for t in rec.topics}
    if not verdict["ok"] or msgtypes[verdict["topics"]["pose"]] == "tf2_msgs/msg/TFMessage":
        return
    for kind in ("wrench", "pose"):
        scan = scans[verdict["topics"][kind]]
        scan.rest = scan.rest if scan.rest is not None else {}
        scan.rest[kind] = []


def _rest_force(scans: dict[str, _TopicScan]) -> dict[str, Any] | None:
    """The force at rest over the scanned samples (irdp_data/rest_force.py), stamps sorted."""
    from irdp_data.rest_force import force_at_rest, rest_warning

    got = {k: np.array(v, np.float64) for s in scans.values() if s.rest for k, v in s.rest.items()}
    if set(got) != {"wrench", "pose"} or min(len(v) for v in got.values()) < 2:
        return None
    w, p = (got[k][np.argsort(got[k][:, 0], kind="stable")] for k in ("wrench", "pose"))
    keep = np.concatenate([[True], np.diff(p[:, 0]) > 0])  # repeated stamps: the first
    p = p[keep]
    rest = force_at_rest(p[:, 0].astype(np.int64), p[:, 1:4], p[:, 4:8], w[:, 1:4], force_t_ns=w[:, 0].astype(np.int64))
    out = {"force_n": None if np.isnan(rest.force_n) else rest.force_n, "rest_s": rest.rest_s}
    if rest.force_n == rest.force_n:
        out["vt_error_m"] = rest.vt_error_m
    out["warning"] = rest_warning(rest)
    return out


def _streams(rec: Any) -> dict[str, Any]:
    """Candidates per stream kind, and what the ingest's own topic selection says."""
    from irdp_data.ingest import select_streams
    from irdp_data.ingest_config import IngestConfig
    from irdp_data.messages import stream_kinds

    candidates: dict[str, list[str]] = {"camera": [], "wrench": [], "pose": []}
    for t in rec.topics:
        for kind in stream_kinds(t.msgtype):
            candidates[kind].append(t.name)
    verdicts = {}
    for label, cfg in (("defaults", IngestConfig()), ("--no-camera", IngestConfig(no_camera=True))):
        try:
            choice = select_streams(rec, cfg)
            verdicts[label] = {"ok": True, "topics": dict(choice.topics), "notes": list(choice.notes)}
        except IrdpError as err:
            verdicts[label] = {"ok": False, "error": getattr(err, "reason", str(err))}
    return {"candidates": candidates, "ingest": verdicts}


def _topic_entry(t: Any, s: _TopicScan, read_stamps: bool, gap_factor: float) -> dict[str, Any]:
    """One topic's line of the description: what the index says, and what reading it found."""
    entry: dict[str, Any] = {
        "name": t.name,
        "msgtype": t.msgtype,
        "msgtypes": list(t.msgtypes),
        "count": t.count,
        "connections": t.connections,
        "encoding": t.encoding,
        "decodable": t.decodable,
    }
    if not t.decodable:
        entry["problem"] = f"unsupported message encoding {t.encoding} on topic {t.name}"
    if read_stamps:
        use_header = bool(s.header_ns) and not s.headerless
        stamps = np.frombuffer(s.header_ns if use_header else s.log_ns, dtype=np.int64)
        entry["stamps"] = "header" if use_header else "log"
        entry.update(stamp_stats(stamps, gap_factor))
        if use_header and len(s.header_ns) == len(s.log_ns):
            offset_ms = (np.frombuffer(s.log_ns, dtype=np.int64) - stamps) / 1e6
            entry["log_minus_stamp_ms"] = {
                "median": float(np.median(offset_ms)),
                "min": float(offset_ms.min()),
                "max": float(offset_ms.max()),
            }
        entry["frame_ids"] = list(s.frame_ids)
        if s.tf_pairs:
            entry["tf"] = list(s.tf_pairs)
        if s.image:
            entry["image"] = s.image
        if s.decode_errors:
            entry["decode_errors"] = s.decode_errors
            entry["first_decode_error"] = s.first_error
    return entry


def describe(path: str | Path, gap_factor: float = 5.0, read_stamps: bool = True) -> dict[str, Any]:
    """Everything `inspect` reports about one recording, as plain JSON-able data.

    A file that cannot be opened gives {"path", "error"} instead of raising. A truncated or
    damaged one is described as far as it can be read (salvage mode), its losses in "warnings"
    and "partial" (the ingest refuses it without --salvage).
    """
    from irdp_data.readers import open_recording

    path = Path(path)
    try:
        rec = open_recording(path, salvage=True)
    except IrdpError as err:
        return {"path": str(path), "error": str(err)}
    with rec:
        desc: dict[str, Any] = {
            "path": str(path),
            "format": rec.format,
            "start_s": rec.start_ns / 1e9,
            "end_s": rec.end_ns / 1e9,
            "duration_s": (rec.end_ns - rec.start_ns) / 1e9,
            "messages": sum(t.count for t in rec.topics),
            "warnings": list(rec.warnings),
            "metadata": rec.metadata,
        }
        scans = {t.name: _TopicScan() for t in rec.topics}
        desc["streams"] = _streams(rec)
        _rest_topics(desc["streams"], scans, rec)
        stamps_error = None
        if read_stamps and scans:
            try:
                _scan_messages(rec, scans, desc["messages"])
            except IrdpError as err:  # the file breaks off while reading: report what was read
                stamps_error = str(err)
        topics = [_topic_entry(t, scans[t.name], read_stamps, gap_factor) for t in rec.topics]
        desc["topics"] = topics
        if stamps_error:
            desc["read_error"] = stamps_error
        desc["warnings"] = list(rec.warnings)  # with what reading found
        if rec.losses:
            desc["partial"] = list(rec.losses)
        if read_stamps and not stamps_error:
            desc["rest_force"] = _rest_force(scans)
    return desc


# ------------------------------------------------------------------------------ human output
def _num(v: float | None, fmt: str = ".1f") -> str:
    return "-" if v is None else format(v, fmt)


def _problems(t: dict[str, Any], gap_factor: float) -> list[str]:
    out = []
    if t.get("problem"):
        out.append(t["problem"])
    if t.get("repeated"):
        out.append(f"{t['repeated']} repeated {t['stamps']} stamps")
    if t.get("backwards"):
        out.append(f"{t['backwards']} backwards {t['stamps']} stamps")
    if t.get("gaps"):
        out.append(f"{t['gaps']} gaps > {gap_factor:g}x median period (longest {t['max_gap_s']:.3f} s)")
    off = t.get("log_minus_stamp_ms")
    if off and max(abs(off["median"]), abs(off["max"]), abs(off["min"])) >= 1.0:
        out.append(f"log time - stamp: median {off['median']:.1f} ms, range {off['min']:.1f} .. {off['max']:.1f} ms")
    if t.get("decode_errors"):
        out.append(f"{t['decode_errors']} undecodable messages, first: {t['first_decode_error']}")
    if len(t.get("msgtypes", ())) > 1:
        out.append(f"several types on one topic: {', '.join(t['msgtypes'])}")
    return out


def format_description(desc: dict[str, Any], gap_factor: float = 5.0) -> str:
    """The human table for one `describe` result."""
    if "error" in desc:
        return f"{desc['path']}\n  error: {desc['error']}\n"
    lines = [desc["path"]]
    lines.append(
        f"  format {desc['format']}, duration {desc['duration_s']:.3f} s (log time {desc['start_s']:.3f} .. "
        f"{desc['end_s']:.3f}), {len(desc['topics'])} topics, {desc['messages']} messages"
    )
    lines += [f"  warning: {w}" for w in desc["warnings"]]
    if desc.get("read_error"):
        lines.append(f"  read error: {desc['read_error']}")
    for name, values in desc["metadata"].items():
        lines.append(f"  metadata {name}: " + ", ".join(f"{k}={v}" for k, v in values.items())[:200])
    topics = desc["topics"]
    if topics:
        w_name = max(5, *(len(t["name"]) for t in topics))
        w_type = max(4, *(len(t["msgtype"]) for t in topics))
        lines.append(f"  {'topic':<{w_name}}  {'type':<{w_type}}  {'count':>7}  {'conn':>4}  {'rate Hz':>8}  stamps")
        for t in topics:
            stamps = t.get("stamps", "-")
            lines.append(
                f"  {t['name']:<{w_name}}  {t['msgtype']:<{w_type}}  {t['count']:>7}  {t['connections']:>4}  "
                f"{_num(t.get('rate_hz')):>8}  {stamps}"
            )
            extra = []
            if t.get("image"):
                extra.append(f"image {t['image']}")
            if t.get("frame_ids") and t["frame_ids"] != [""]:
                extra.append("frame_id " + ", ".join(repr(f) for f in t["frame_ids"]))
            elif t.get("frame_ids") == [""]:
                extra.append("frame_id empty")
            if t.get("tf"):
                extra.append("tf " + "; ".join(t["tf"]))
            for note in extra + _problems(t, gap_factor):
                lines.append(f"  {'':<{w_name}}    {note}")
    counts = {t["name"]: t["count"] for t in topics}

    def _cand(name: str) -> str:  # a stream this short cannot be synchronized into anything useful
        return f"{name} (only {counts[name]} messages)" if counts[name] < _FEW else name

    cand = desc["streams"]["candidates"]
    lines.append(
        "  candidates: " + "; ".join(f"{k} {', '.join(map(_cand, v)) if v else 'none'}" for k, v in cand.items())
    )
    for label, verdict in desc["streams"]["ingest"].items():
        if verdict["ok"]:
            chosen = ", ".join(f"{k} {v}" for k, v in verdict["topics"].items())
            lines.append(f"  ingest ({label}): {chosen}" + "".join(f" [{n}]" for n in verdict["notes"]))
        else:
            lines.append(f"  ingest ({label}): cannot: {verdict['error']}")
    lines += _rest_lines(desc.get("rest_force"))
    return "\n".join(lines) + "\n"


def _rest_lines(rest: dict[str, Any] | None) -> list[str]:
    if not rest:
        return []
    if rest["force_n"] is None:
        lines = ["  force at rest: the TCP never stands still for 0.5 s"]
    else:
        lines = [
            f"  force at rest: {rest['force_n']:.2f} N over {rest['rest_s']:.1f} s still "
            f"(virtual target {rest['vt_error_m'] * 1e3:.1f} mm off in free space)"
        ]
    return lines + ([f"  warning: {rest['warning']}"] if rest["warning"] else [])


def run(args: argparse.Namespace) -> int:
    from irdp_data.readers import RecordingWarning

    failed = 0
    results = []
    for path in args.paths:
        with warnings.catch_warnings():  # the description lists them itself
            warnings.simplefilter("ignore", RecordingWarning)
            desc = describe(path, gap_factor=args.gap_factor, read_stamps=not args.no_stamps)
        failed += "error" in desc
        if args.json:
            results.append(desc)
        else:
            print(format_description(desc, args.gap_factor), flush=True)
    if args.json:
        json.dump(results, sys.stdout, indent=1, default=str)
        print()
    return 2 if failed else 0
