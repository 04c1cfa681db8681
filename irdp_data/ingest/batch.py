"""Many recordings into one dataset: one at a time, or in worker processes that each stage a
private one-episode dataset which is then committed into the target under its lock."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias

from irdp_data.config import config_to_dict, load_config
from irdp_data.errors import ConfigError, IrdpError
from irdp_data.ingest.digest import digest_started, source_digest
from irdp_data.ingest_config import IngestConfig, with_scaled_decode

if TYPE_CHECKING:  # the pipeline (readers, the grid) loads in the functions, while the first input hashes
    from irdp_data.ingest.report import IngestReport

__all__ = ["ingest_files"]

_Result: TypeAlias = "IngestReport | IrdpError"  # what one input came to; an error pickles as its one line


def ingest_files(
    paths: list[str | Path], out: str | Path, cfg: IngestConfig, *, progress: bool = True, ray: str | None = None
) -> list[IngestReport]:
    """Ingest several recordings into `out`, one episode each, `cfg.jobs` at a time.

    With jobs > 1 each file is ingested by a worker process into a private dataset, which is then
    copied into `out` under its lock (the only serialised part). A bad file raises its IrdpError
    (episodes committed before it stay) unless cfg.skip_bad: then it is reported as "failed"
    and the batch carries on. With `ray` ("local" or a cluster address) the files are Ray tasks
    instead (ray_batch.py), committed here in input order.
    """
    cfg, root = batch_config(cfg, out)
    reports: list[IngestReport] = []
    done = _Tally(cfg.skip_bad, reports).add
    if ray is not None:
        from irdp_data.ingest.ray_batch import ingest_on_ray  # here: ray is an optional extra
        from irdp_data.ingest.segments import segmenting

        if segmenting(cfg):
            raise ConfigError(
                "--ray: expected no --split-on-gap / --split-topic / --trim-static (they run in one process)"
            )

        ingest_on_ray(paths, out, cfg, root, done, ray)
    elif cfg.jobs == 1:
        _ingest_in_process(paths, out, cfg, root, progress, done)
    else:
        _ingest_in_workers(paths, out, cfg, root, done)
    return reports


def batch_config(cfg: IngestConfig, out: str | Path) -> tuple[IngestConfig, dict[str, Any]]:
    """The batch's configuration, decided once for every worker (a worker's stage is a new
    dataset, no guide to how `out` decodes: `with_scaled_decode`), and the root attributes a
    new `out` starts with."""
    cfg = with_scaled_decode(cfg, _stored_config(Path(out)))
    resolved = config_to_dict(cfg)
    return cfg, {"ingest_config": resolved, "stiffness_params": resolved["stiffness"]}


def _stored_config(out: Path) -> dict[str, Any] | None:
    """The ingest configuration `out` stores (its root zarr.json), None when it is not a dataset yet."""
    meta = out / "zarr.json"
    if not meta.is_file():
        return None
    try:
        return json.loads(meta.read_text()).get("attributes", {}).get("ingest_config")
    except ValueError:
        return None  # not a dataset of ours: the writer refuses it with its own line


class _Tally:
    """Collects the reports in the order inputs finish, printing each; a failure raises unless skip_bad."""

    def __init__(self, skip_bad: bool, reports: list[IngestReport]) -> None:
        self.skip_bad = skip_bad
        self.reports = reports

    def add(self, result: _Result, source: str) -> None:
        if isinstance(result, IrdpError):
            if not self.skip_bad:
                raise result
            from irdp_data.ingest.report import IngestReport

            result = IngestReport(source, "failed", str(result))
        self.reports.append(result)
        print(f"failed: {result.message}" if result.status == "failed" else result.message, flush=True)


def _ingest_in_process(
    paths: list[str | Path],
    out: str | Path,
    cfg: IngestConfig,
    root: dict[str, Any],
    progress: bool,
    done: Callable[[_Result, str], None],
) -> None:
    from irdp_data.ingest.segments import ingest_segmented, segmenting

    early = digest_started(paths[0]) if paths and not segmenting(cfg) else contextlib.nullcontext()
    with early:  # the first input is hashed while the rest of the ingest loads
        from irdp_data.ingest.pipeline import ingest_file
        from irdp_data.store import DatasetWriter

        with DatasetWriter(out, root_attrs=root) as writer:
            for p in paths:
                try:
                    if segmenting(cfg):  # several episodes from one recording
                        for report in ingest_segmented(p, writer, cfg, progress=progress):
                            done(report, str(p))
                        continue
                    result: _Result = ingest_file(p, writer, cfg, progress=progress)
                except IrdpError as err:
                    result = err
                done(result, str(p))


def _ingest_in_workers(
    paths: list[str | Path],
    out: str | Path,
    cfg: IngestConfig,
    root: dict[str, Any],
    done: Callable[[_Result, str], None],
) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed  # here: only --jobs > 1 needs processes

    from irdp_data.ingest.decode import usable_cores
    from irdp_data.store import remove_stages

    jobs = max(1, min(cfg.jobs, len(paths), usable_cores()))  # more workers than files or cores only cost memory
    try:
        with ProcessPoolExecutor(max_workers=jobs, initializer=_exit_with_parent, initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(_stage_worker, str(p), str(out), cfg, i % jobs): str(p) for i, p in enumerate(paths)}
            try:
                for fut in as_completed(futures):
                    done(_commit_staged(*fut.result(), out, root), futures[fut])
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise
    finally:  # stages of inputs that were running when the batch stopped (an error, Ctrl-C)
        remove_stages(Path(out), os.getpid())


def _exit_with_parent(parent_pid: int) -> None:
    """Worker initializer: leave when the ingest process dies (even by kill -9).

    A pool worker holds both ends of its task pipe, so it never sees EOF from a dead parent and
    would otherwise wait forever, keeping the parent's stdout/stderr open.
    """
    import threading

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="irdp-parent-watch").start()


def _stage_worker(
    path: str, target: str, cfg: IngestConfig, position: int, progress: bool = True, owner_pid: int | None = None
) -> tuple[_Result, str | None]:
    """In a worker process: ingest one file into a private dataset beside the target.

    The stage is named after the ingest process that owns it (`owner_pid`; by default this
    worker's parent, the `--jobs` ingest), not the worker, so the next writer can tell a live
    batch's stages from a killed one's. Returns (report, stage folder) or (the error, None);
    IrdpErrors pickle as their one line.
    """
    from irdp_data.ingest.pipeline import ingest_file
    from irdp_data.ingest.report import IngestReport
    from irdp_data.store import DatasetWriter, open_dataset, stage_name

    stage = stage_name(Path(target), owner_pid if owner_pid is not None else os.getppid())
    try:
        size_wh = None  # frames are resized to what the target stores (ingest_file's rule)
        if (Path(target) / "zarr.json").is_file():
            sha256, _ = source_digest(path)
            existing = open_dataset(target)
            known = [ep.get("sha256") for ep in existing.attrs.get("episodes", [])]
            if "camera0_rgb" in existing.arrays and cfg.image_size is None:
                height, width = existing.arrays["camera0_rgb"].shape[1:3]
                size_wh = (int(width), int(height))
            if sha256 in known:
                msg = f"skipped {path}: already in {target} as episode {known.index(sha256)} (sha256 {sha256[:12]})"
                return IngestReport(path, "skipped", msg, episode=known.index(sha256)), None
        with DatasetWriter(stage) as w:
            report = ingest_file(path, w, cfg, progress=progress, progress_position=position, image_size_wh=size_wh)
        return report, str(stage)
    except IrdpError as err:
        _remove_stage(stage)
        return err, None


def _remove_stage(stage: Path) -> None:
    shutil.rmtree(stage, ignore_errors=True)
    stage.with_name(f".{stage.name}.lock").unlink(missing_ok=True)


def _fit_frames(src: Any, writer: Any, report: IngestReport) -> Callable[[dict[str, Any]], dict[str, Any]] | None:
    """A worker that started before the target held frames stored them at their own size: resize
    them to the target's on the copy (what an in-process ingest does while decoding), said once."""
    from irdp_data.images import resize_rgb

    want, have = writer.image_size("camera0_rgb"), None
    if "camera0_rgb" in src.arrays:
        height, width = src.arrays["camera0_rgb"].shape[1:3]
        have = (int(width), int(height))
    if want is None or have is None or want == have:
        return None
    print(
        f"warning: {report.source}: camera frames are {have[0]}x{have[1]}, resized to the dataset's {want[0]}x{want[1]}"
    )

    def fit(slab: dict[str, Any]) -> dict[str, Any]:
        import numpy as np

        slab["camera0_rgb"] = np.stack([resize_rgb(f, want) for f in slab["camera0_rgb"]])
        return slab

    return fit


def _commit_staged(result: _Result, stage: str | None, out: str | Path, root: dict[str, Any]) -> _Result:
    """What a worker returned, (report, stage folder) or (error, None), committed into `out`; the
    stage is removed either way. A commit that fails is reported like a bad file."""
    if stage is None:
        return result
    try:
        return _commit_stage(Path(stage), out, root, result)
    except IrdpError as err:
        return err
    finally:
        _remove_stage(Path(stage))


def _commit_stage(stage: Path, out: str | Path, root: dict[str, Any], report: IngestReport) -> IngestReport:
    """Copy a worker's one-episode dataset into `out` under its lock."""
    from irdp_data.ingest.pipeline import check_dataset_config, source_changed
    from irdp_data.store import DatasetWriter, copy_episode, open_dataset

    src = open_dataset(stage)
    with DatasetWriter(out, root_attrs=root) as writer:
        if writer.has_source(src.episode_info(0)["sha256"]):  # another ingest committed it meanwhile
            return dataclasses.replace(report, status="skipped", message=f"skipped {report.source}: already in {out}")
        check_dataset_config(writer, load_config(IngestConfig, None, root["ingest_config"]))
        info = src.episode_info(0)
        changed = source_changed(writer.attrs["episodes"], info["source"], info["sha256"])
        if changed is not None:  # the worker's private dataset could not know
            print(f"warning: {report.source}: {changed}", file=sys.stderr, flush=True)
        copy_episode(src, 0, writer, transform=_fit_frames(src, writer, report))
        episode = int(writer.attrs["n_episodes"]) - 1
    message = report.message.replace(f"episode {report.episode}", f"episode {episode}", 1)
    return dataclasses.replace(report, episode=episode, message=message)
