"""Import a LeRobot v3.0 dataset that has a wrench and a TCP pose into an irdp dataset.

  irdp-data import-lerobot my_lerobot_dataset --out my.zarr
  irdp-data import-lerobot DIR --out my.zarr --state-key observation.eef --quat-order wxyz \\
      --wrench-key observation.ft --wrench-frame world --camera-key observation.images.wrist

So a LeRobot user with a force sensor can train ImplicitRDP. Each LeRobot episode becomes one irdp
episode, appended with the store's atomic episode commit. The TCP pose is read from `--state-key`
(position at columns pos-start..+3, then the quaternion), the wrench from `--wrench-key`; the
world/TCP wrench pair is completed with irdp_data/frames.py and stiffness and virtual target are
recomputed from the world force with the given ACP parameters (irdp_data/compliance.py), exactly
as an ingest does. Timestamps: LeRobot's (seconds since the episode start) plus the episode's
`irdp/start_time_s` where an irdp export wrote one, else plus 0. Frames are decoded with PyAV at
their LeRobot times (`from_timestamp` + timestamp). An episode whose imported arrays hash to one
already in the dataset is skipped, so importing twice is a no-op.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import re
import string
import sys
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any, Literal

import numpy as np

from irdp_data.compliance import StiffnessParams, adaptive_stiffness, virtual_target
from irdp_data.errors import BadValueError, DatasetError, DecodeError
from irdp_data.frames import wrench_tcp_to_world, wrench_world_to_tcp
from irdp_data.ingest.feed import MAX_FORCE_N, MAX_POSITION_M, MAX_TORQUE_NM

__all__ = ["HELP", "LerobotImportConfig", "import_lerobot", "add_arguments", "run"]

HELP = "import a LeRobot v3.0 dataset with a wrench and a TCP pose into an irdp dataset"

_SLAB_ROWS = 64
_SYNC_TOLERANCE_S = 1e-4  # LeRobot's own check_timestamps_sync tolerance
# The placeholders LeRobot v3.0 fills in info.json's path templates, per template.
_PLACEHOLDERS = {"data_path": ("chunk_index", "file_index"), "video_path": ("video_key", "chunk_index", "file_index")}
_INT_SPEC = re.compile(r"0?[1-9]?[0-9]?d?")  # what LeRobot's templates use: "03d"


@dataclass(frozen=True)
class LerobotImportConfig:
    """Which LeRobot features hold the streams, and how to read them."""

    state_key: str = "observation.state"  # feature with the TCP pose in the world/base frame
    pos_start: int = 0  # position [m] = state[pos_start : pos_start + 3], quaternion = the next 4
    quat_order: Literal["xyzw", "wxyz"] = "xyzw"  # order of the quaternion in the state
    wrench_key: str = "observation.wrench"  # feature with [Fx, Fy, Fz, Tx, Ty, Tz] in N, N m
    wrench_frame: Literal["tcp", "world"] = "tcp"  # frame the wrench is expressed in
    wrench_sign: Literal[1, -1] = 1  # -1 for sensors reporting the force the robot applies
    camera_key: str | None = "observation.images.camera0"  # a video feature; None: store no images
    stiffness: StiffnessParams | None = None  # None: the dataset's, else the paper's defaults


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise DatasetError(f"{path}: cannot read: {' '.join(str(err).split())}") from None


def _read_table(path: Path, columns: list[str] | None = None) -> Any:
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, columns=columns)
    except Exception as err:  # pyarrow raises several types for missing/corrupt files and columns
        raise DatasetError(f"{path}: cannot read parquet: {' '.join(str(err).split())}") from None


def _column(table: Any, key: str, path: Path, width: int | None = None) -> np.ndarray:
    """One numeric column as a numpy array: (n,), or (n, D) for lists, whose rows must all have
    the same length D >= `width`."""
    import pyarrow as pa
    import pyarrow.compute as pc

    col = table.column(key).combine_chunks()
    if col.null_count:
        raise BadValueError(
            f"{key}: no value at row {int(np.argmax(col.is_null().to_numpy(zero_copy_only=False)))}", file=path
        )
    listed = pa.types.is_fixed_size_list(col.type) or pa.types.is_list(col.type) or pa.types.is_large_list(col.type)
    kind = col.type.value_type if listed else col.type
    if not (pa.types.is_floating(kind) or pa.types.is_integer(kind)):
        raise DatasetError(f"{path}: column {key!r} holds {col.type}, expected numbers")
    if not listed:
        return col.to_numpy(zero_copy_only=False)
    lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False)
    short = (lengths != lengths[0]) | (lengths < (width or 0)) if len(lengths) else lengths.astype(bool)
    if short.any():
        i = int(np.argmax(short))
        raise BadValueError(
            f"{key}: row {i} has {lengths[i]} values, expected {width or lengths[0]} or more", file=path
        )
    values = col.flatten().to_numpy(zero_copy_only=False)
    return values.reshape(len(col), int(lengths[0]) if len(lengths) else 0)


def _inside(root: Path, rel: str, where: str) -> Path:
    """`root / rel` where that stays inside `root`: no absolute path, no `..`, no symlink out."""
    pure = PurePosixPath(rel)
    if not rel or pure.is_absolute() or ".." in pure.parts or "\\" in rel:
        raise DatasetError(f"{where}: {rel!r} leaves the dataset folder")
    path = root / rel
    try:
        real, base = path.resolve(), root.resolve()
    except (OSError, RuntimeError):  # a symlink loop
        raise DatasetError(f"{where}: {rel!r} cannot be resolved (a symlink loop?)") from None
    if base not in real.parents:
        raise DatasetError(f"{where}: {rel!r} leads outside the dataset folder")
    return path


def _dataset_file(root: Path, info: dict[str, Any], name: str, **values: int | str) -> Path:
    """The file `info[name]` names for `values`: only LeRobot's placeholders of that template,
    integers with an integer format ("03d"), no attribute or item access; inside `root`."""
    where = f"{root}/meta/info.json: {name}"
    template = info.get(name)
    if not isinstance(template, str):
        raise DatasetError(f"{where} is {template!r}, expected a path template")
    try:
        pieces = list(string.Formatter().parse(template))
    except ValueError as err:
        raise DatasetError(f"{where} {template!r}: {err}") from None
    known, text = _PLACEHOLDERS[name], []
    for literal, placeholder, spec, conversion in pieces:
        text.append(literal)
        if placeholder is None:
            continue
        value = values.get(placeholder or "")
        if value is None or conversion or not _INT_SPEC.fullmatch(spec or "") or (spec and isinstance(value, str)):
            raise DatasetError(
                f"{where} {template!r}: unknown placeholder {{{placeholder}{':' + spec if spec else ''}}};"
                f" expected {', '.join('{' + k + '}' for k in known)}"
            )
        text.append(format(value, spec or ""))
    return _inside(root, "".join(text), where)


def _index(ep: dict[str, Any], key: str, where: str) -> int:
    value = ep.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise DatasetError(f"{where}: {key} is {value!r}, expected an integer >= 0")
    return value


def _seconds(ep: dict[str, Any], key: str, where: str) -> float:
    value = ep.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise DatasetError(f"{where}: {key} is {value!r}, expected finite seconds >= 0")
    return float(value)


def _check_features(root: Path, info: dict[str, Any], cfg: LerobotImportConfig) -> None:
    feats = info.get("features", {})
    need = {cfg.state_key: cfg.pos_start + 7, cfg.wrench_key: 6}
    for key, width in need.items():
        if key not in feats:
            raise DatasetError(f"{root}/meta/info.json: no feature {key!r}; features are {sorted(feats)}")
        shape = feats[key].get("shape", [])
        if len(shape) != 1 or shape[0] < width:
            raise DatasetError(
                f"{root}/meta/info.json: feature {key!r} has shape {shape}, expected ({width},) or wider"
            )
    if cfg.camera_key is not None:
        ft = feats.get(cfg.camera_key)
        if ft is None:
            raise DatasetError(
                f"{root}/meta/info.json: no feature {cfg.camera_key!r} (pass --camera-key, or --no-camera)"
            )
        if ft.get("dtype") != "video":
            raise DatasetError(
                f"{root}/meta/info.json: {cfg.camera_key!r} is {ft.get('dtype')!r}; only video features are imported"
            )


def _episodes(root: Path) -> list[dict[str, Any]]:
    """The rows of meta/episodes, their indices and lengths checked, in episode order."""
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise DatasetError(f"{root}: no meta/episodes/chunk-*/file-*.parquet")
    rows = []
    for f in files:
        table = _read_table(_inside(root, str(f.relative_to(root)), f"{root}/meta/episodes"))
        for row in table.drop_columns([c for c in table.column_names if c.startswith("stats/")]).to_pylist():
            where = f"{f}: episode {row.get('episode_index')!r}"
            _index(row, "episode_index", where)
            if _index(row, "length", where) == 0:
                raise DatasetError(f"{where}: length 0")
            rows.append(row)
    indices = [r["episode_index"] for r in rows]
    if len(set(indices)) != len(indices):
        raise DatasetError(f"{root}/meta/episodes: an episode_index appears twice")
    return sorted(rows, key=lambda r: r["episode_index"])


def _sha256_file(path: Path, cache: dict[Path, str]) -> str:
    if path not in cache:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        cache[path] = h.hexdigest()
    return cache[path]


def _physics(pos: np.ndarray, quat: np.ndarray, wrench: np.ndarray, cfg: LerobotImportConfig) -> dict[str, np.ndarray]:
    """The contract's physical arrays from pose and wrench (what an ingest derives from its streams)."""
    wrench = cfg.wrench_sign * wrench
    if cfg.wrench_frame == "tcp":
        w_tcp, w_world = wrench, wrench_tcp_to_world(wrench, quat)
    else:
        w_tcp, w_world = wrench_world_to_tcp(wrench, quat), wrench
    k = adaptive_stiffness(w_world[:, :3], cfg.stiffness)
    return {
        "tcp_pos": pos,
        "tcp_quat": quat,
        "wrench_tcp": w_tcp,
        "wrench_world": w_world,
        "stiffness": k,
        "virtual_target": virtual_target(pos, w_world[:, :3], k),
    }


def _episode_lowdim(
    root: Path, info: dict[str, Any], ep: dict[str, Any], cfg: LerobotImportConfig, tables: dict[Path, Any]
) -> dict[str, np.ndarray]:
    where = f"{root}/meta/episodes: episode {ep['episode_index']}"
    chunk, file = _index(ep, "data/chunk_index", where), _index(ep, "data/file_index", where)
    path = _dataset_file(root, info, "data_path", chunk_index=chunk, file_index=file)
    if path not in tables:
        tables.clear()  # one data file in memory at a time
        tables[path] = _read_table(path, ["episode_index", "frame_index", "timestamp", cfg.state_key, cfg.wrench_key])
    table = tables[path]
    e = ep["episode_index"]
    mask = _column(table, "episode_index", path) == e
    frame_index = _column(table, "frame_index", path)[mask]
    order = np.argsort(frame_index, kind="stable")
    where = f"{path}: episode {e}"
    if len(order) != ep["length"] or not np.array_equal(frame_index[order], np.arange(ep["length"])):
        raise DatasetError(f"{where}: has {len(order)} rows with frame_index not 0..{ep['length'] - 1}")
    t_s = _column(table, "timestamp", path)[mask][order].astype(np.float64)
    state = _column(table, cfg.state_key, path, cfg.pos_start + 7)[mask][order].astype(np.float64)
    wrench = _column(table, cfg.wrench_key, path, 6)[mask][order][:, :6].astype(np.float64)
    fps = float(info["fps"])
    if not np.isfinite(t_s).all() or np.abs(t_s - np.arange(len(t_s)) / fps).max(initial=0.0) > _SYNC_TOLERANCE_S:
        raise DatasetError(f"{where}: timestamps are not frame_index / fps ({fps:g} Hz); irdp datasets are on a grid")
    pos = state[:, cfg.pos_start : cfg.pos_start + 3]
    quat = state[:, cfg.pos_start + 3 : cfg.pos_start + 7]
    if cfg.quat_order == "wxyz":
        quat = quat[:, [1, 2, 3, 0]]
    norms = _check_values(f"{path} episode {e}", cfg, state, pos, quat, wrench)
    start = _seconds(ep, "irdp/start_time_s", where) if ep.get("irdp/start_time_s") is not None else 0.0
    rows = _physics(pos, quat / norms[:, None], wrench, cfg)
    rows["timestamp"] = start + t_s
    return rows


def _check_values(
    file: str, cfg: LerobotImportConfig, state: np.ndarray, pos: np.ndarray, quat: np.ndarray, wrench: np.ndarray
) -> np.ndarray:
    """Refuse what an ingest refuses (non-finite, beyond the ingest's force, torque and position
    bounds, a quaternion that is not one); returns the quaternions' norms."""
    for key, value in ((cfg.state_key, state), (cfg.wrench_key, wrench)):
        bad = ~np.isfinite(value).all(axis=1)
        if bad.any():
            raise BadValueError(f"{key}: non-finite value at frame {int(np.argmax(bad))}", file=file)
    for key, value, limit, what in (
        (cfg.wrench_key, wrench[:, :3], MAX_FORCE_N, "N (force)"),
        (cfg.wrench_key, wrench[:, 3:], MAX_TORQUE_NM, "N m (torque)"),
        (cfg.state_key, pos, MAX_POSITION_M, "m (position)"),
    ):
        bad = (np.abs(value) > limit).any(axis=1)
        if bad.any():
            raise BadValueError(
                f"{key}: absurd value beyond {limit:g} {what} at frame {int(np.argmax(bad))}", file=file
            )
    norms = np.linalg.norm(quat, axis=1)
    if (np.abs(norms - 1.0) > 1e-3).any():
        i = int(np.argmax(np.abs(norms - 1.0)))
        raise BadValueError(
            f"{cfg.state_key}: quaternion norm {norms[i]:.4g} at frame {i} (check --pos-start / --quat-order)",
            file=file,
        )
    return norms


def _frames(root: Path, info: dict[str, Any], ep: dict[str, Any], key: str) -> tuple[Path, Any]:
    """The episode's video file and an iterator over its frames (RGB uint8), in order."""
    from irdp_data.export.video import read_frames

    where = f"{root}/meta/episodes: episode {ep['episode_index']}"
    if f"videos/{key}/chunk_index" not in ep:
        raise DatasetError(f"{where}: no videos/{key}/... columns")
    chunk, file = _index(ep, f"videos/{key}/chunk_index", where), _index(ep, f"videos/{key}/file_index", where)
    path = _dataset_file(root, info, "video_path", video_key=key, chunk_index=chunk, file_index=file)
    if not path.is_file():
        raise DecodeError(f"episode {ep['episode_index']}: video file missing", file=path)
    t0, t1 = _seconds(ep, f"videos/{key}/from_timestamp", where), _seconds(ep, f"videos/{key}/to_timestamp", where)
    if t1 <= t0:
        raise DatasetError(f"{where}: videos/{key}/to_timestamp {t1:g} s is not after from_timestamp {t0:g} s")
    return path, (frame for _, frame in read_frames(path, t0, t1))


def _dataset_config(cfg: LerobotImportConfig, fps: float, stored: dict[str, Any] | None) -> dict[str, Any]:
    """The ingest configuration this import amounts to (stored like an ingest's, so that a later
    ingest or import into the same dataset is held to the same rate, camera and stiffness); what
    `cfg` leaves unset comes from the dataset's `stored` one, as for an ingest."""
    from irdp_data.config import config_to_dict
    from irdp_data.ingest_config import IngestConfig, with_dataset_settings

    ingest = with_dataset_settings(
        IngestConfig(
            rate_hz=fps,
            no_camera=cfg.camera_key is None,
            wrench_sign=cfg.wrench_sign,
            wrench_frame=cfg.wrench_frame,
            stiffness=cfg.stiffness,
            jpeg_scaled_decode=False,  # no JPEGs here; a later ingest into it decodes them in full, as before
        ),
        stored,
    )
    return config_to_dict(ingest)


def _check_stored(target: Path, stored: dict[str, Any], resolved: dict[str, Any]) -> None:
    """The dataset's settings that every episode shares, as this import would store them."""
    from irdp_data.ingest_config import matching_flags

    for key in ("rate_hz", "no_camera", "stiffness"):  # the store itself checks the frame size
        if key in stored and stored[key] != resolved[key]:
            raise DatasetError(
                f"{target}: dataset was built with {key}={stored[key]}, got {key}={resolved[key]};"
                f" {matching_flags(key, stored[key], resolved[key])} would match"
            )


def _read_info(root: Path, cfg: LerobotImportConfig) -> tuple[dict[str, Any], float]:
    """meta/info.json, checked: the codebase version, the features `cfg` names, the rate."""
    if not (root / "meta" / "info.json").is_file():
        raise DatasetError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    info = _read_json(_inside(root, "meta/info.json", str(root)))
    if not isinstance(info, dict) or info.get("codebase_version") != "v3.0":
        version = info.get("codebase_version") if isinstance(info, dict) else None
        raise DatasetError(
            f"{root}/meta/info.json: codebase_version {version!r}, expected 'v3.0'"
            " (convert older datasets with lerobot's converter first)"
        )
    _check_features(root, info, cfg)
    fps = info.get("fps")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps <= 1e4:
        raise DatasetError(f"{root}/meta/info.json: fps is {fps!r}, expected a rate in Hz")
    return info, float(fps)


def _labels(ep: dict[str, Any], where: str) -> dict[str, Any]:
    """task, and the success and tags an irdp export kept (`irdp/success`, `irdp/tags`)."""
    tasks, success, tags = ep.get("tasks") or [None], ep.get("irdp/success"), ep.get("irdp/tags") or []
    if success is not None and not isinstance(success, bool):
        raise DatasetError(f"{where}: irdp/success is {success!r}, expected true, false or null")
    if not isinstance(tags, list) or not all(isinstance(t, str) for t in tags):
        raise DatasetError(f"{where}: irdp/tags is {tags!r}, expected a list of strings")
    task = tasks[0] if isinstance(tasks, list) and tasks else None
    return {"task": task if isinstance(task, str) else None, "success": success, "tags": tags}


def _episode_digest(rows: dict[str, np.ndarray], video: Path | None, from_s: Any, digests: dict[Path, str]) -> str:
    """What identifies an imported episode: its arrays, and its video file's content and span."""
    sha = hashlib.sha256()
    for key in sorted(rows):
        sha.update(key.encode() + np.ascontiguousarray(rows[key], dtype=np.float64).tobytes())
    if video is not None:
        sha.update(f"{_sha256_file(video, digests)}:{from_s}".encode())
    return sha.hexdigest()


def _append_episode(
    writer: Any, e: int, provenance: dict[str, Any], rows: dict[str, np.ndarray], frames: Any, video: Any
) -> None:
    """One imported episode through the store's episode commit, in slabs; `frames` yields its
    video's frames (None: no camera)."""
    n = len(rows["timestamp"])
    with writer.episode(provenance, flush_rows=_SLAB_ROWS) as ew:
        for r0 in range(0, n, _SLAB_ROWS):
            slab = {k: v[r0 : r0 + _SLAB_ROWS] for k, v in rows.items()}
            if frames is not None:
                images = [f for _, f in zip(range(len(slab["timestamp"])), frames, strict=False)]
                if len(images) != len(slab["timestamp"]):
                    raise DecodeError(f"episode {e}: video has {r0 + len(images)} frames, episode {n}", file=video)
                slab["camera0_rgb"] = np.stack(images)
            ew.append(slab)


def import_lerobot(
    src: str | Path, out: str | Path, cfg: LerobotImportConfig = LerobotImportConfig(), progress: bool = True
) -> tuple[int, int]:
    """Append every episode of the LeRobot v3.0 dataset at `src` to the irdp dataset `out`.
    Returns (episodes imported, episodes skipped as already present)."""
    from tqdm import tqdm

    from irdp_data.store import DatasetWriter

    root = Path(src)
    info, fps = _read_info(root, cfg)
    episodes = _episodes(root)
    new = _dataset_config(cfg, fps, None)  # a new dataset's
    imported = skipped = 0
    tables: dict[Path, Any] = {}
    digests: dict[Path, str] = {}
    with DatasetWriter(out, root_attrs={"ingest_config": new, "stiffness_params": new["stiffness"]}) as writer:
        stored = writer.attrs.get("ingest_config") or {}
        resolved = _dataset_config(cfg, fps, stored or None)
        _check_stored(writer.target, stored, resolved)
        cfg = dataclasses.replace(cfg, stiffness=StiffnessParams(**resolved["stiffness"]))
        bar = tqdm(
            episodes, unit="episode", desc="import lerobot", disable=not progress or None, file=sys.stderr, leave=False
        )
        for ep in bar:
            e, where = ep["episode_index"], f"{root}/meta/episodes: episode {ep['episode_index']}"
            rows = _episode_lowdim(root, info, ep, cfg, tables)
            video, frames = (None, None) if cfg.camera_key is None else _frames(root, info, ep, cfg.camera_key)
            digest = _episode_digest(rows, video, ep.get(f"videos/{cfg.camera_key}/from_timestamp"), digests)
            if writer.has_source(digest):
                skipped += 1
                continue
            provenance = {
                "source": f"{root}#episode={e}",
                "sha256": digest,
                "format": "lerobot-v3.0",
                "topics": {
                    "pose": cfg.state_key,
                    "wrench": cfg.wrench_key,
                    **({"camera": cfg.camera_key} if video else {}),
                },
                "rates_hz": {"pose": fps, "wrench": fps, **({"camera": fps} if video else {})},
                **_labels(ep, where),
            }
            _append_episode(writer, e, provenance, rows, frames, video)
            imported += 1
    return imported, skipped


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "source", metavar="LEROBOT_DIR", help="a LeRobot v3.0 dataset folder (meta/info.json, data/, videos/)"
    )
    p.add_argument("--out", "-o", required=True, metavar="DATASET", help="irdp Zarr dataset to create or append to")
    g = p.add_argument_group("streams")
    g.add_argument(
        "--state-key",
        default="observation.state",
        help="feature holding the TCP pose in the world/base frame (default observation.state)",
    )
    g.add_argument(
        "--pos-start",
        type=int,
        default=0,
        help="column of the state where the position [m] starts; the quaternion follows (default 0)",
    )
    g.add_argument(
        "--quat-order", choices=("xyzw", "wxyz"), default="xyzw", help="quaternion order in the state (default xyzw)"
    )
    g.add_argument(
        "--wrench-key",
        default="observation.wrench",
        help="feature with Fx,Fy,Fz [N], Tx,Ty,Tz [N m] (default observation.wrench)",
    )
    g.add_argument(
        "--wrench-frame", choices=("tcp", "world"), default="tcp", help="frame the wrench is in (default tcp)"
    )
    g.add_argument(
        "--wrench-sign",
        type=int,
        choices=(1, -1),
        default=1,
        help="-1 for sensors that report the force the robot applies (stored: force on the TCP)",
    )
    g.add_argument(
        "--camera-key",
        default="observation.images.camera0",
        help="video feature stored as camera0_rgb (default observation.images.camera0)",
    )
    g.add_argument("--no-camera", action="store_true", help="import force and pose only: store no images")
    g = p.add_argument_group("adaptive stiffness (recomputed from the world force)")
    d = StiffnessParams()  # what a new dataset gets; an existing one's are kept unless given
    for flag, name, text in (
        ("--f-min", "f_min_n", "force [N] below which k = k_max"),
        ("--f-max", "f_max_n", "force [N] above which k = k_min"),
        ("--k-min", "k_min_n_per_m", "lowest stiffness [N/m]"),
        ("--k-max", "k_max_n_per_m", "highest stiffness [N/m]"),
        ("--k-high", "k_high_n_per_m", "stiffness across the force [N/m]"),
    ):
        g.add_argument(flag, dest=name, type=float, help=f"{text} (default: the dataset's, else {getattr(d, name):g})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    given = {
        f.name: getattr(args, f.name) for f in dataclasses.fields(StiffnessParams) if getattr(args, f.name) is not None
    }
    stiffness = StiffnessParams(**given) if given else None
    cfg = LerobotImportConfig(
        state_key=args.state_key,
        pos_start=args.pos_start,
        quat_order=args.quat_order,
        wrench_key=args.wrench_key,
        wrench_frame=args.wrench_frame,
        wrench_sign=args.wrench_sign,
        camera_key=None if args.no_camera else args.camera_key,
        stiffness=stiffness,
    )
    imported, skipped = import_lerobot(
        args.source, args.out, cfg, progress=not args.no_progress and sys.stderr.isatty()
    )
    print(f"{args.out}: {imported} episode(s) imported from {args.source}, {skipped} already present")
    return 0
