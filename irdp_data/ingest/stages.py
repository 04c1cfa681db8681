"""Private stage datasets: one input ingested into a one-episode dataset beside the target (by a
`--jobs` worker, a Ray task or a segment), then committed into the target under its lock.

The stage is named after the ingest process that owns it, so the next writer of the target can
tell a live batch's stages from a killed one's and remove the latter.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias

from irdp_data.config import load_config
from irdp_data.errors import IrdpError
from irdp_data.ingest.digest import source_digest
from irdp_data.ingest_config import IngestConfig

if TYPE_CHECKING:
    from irdp_data.ingest.report import IngestReport

__all__ = ["Result", "stage_worker", "remove_stage", "commit_staged", "commit_stage"]

logger = logging.getLogger(__name__)

Result: TypeAlias = "IngestReport | IrdpError"  # what one input came to; an error pickles as its one line


def stage_worker(
    path: str, target: str, cfg: IngestConfig, position: int, progress: bool = True, owner_pid: int | None = None
) -> tuple[Result, str | None]:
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
        remove_stage(stage)
        return err, None


def remove_stage(stage: Path) -> None:
    shutil.rmtree(stage, ignore_errors=True)
    stage.with_name(f".{stage.name}.lock").unlink(missing_ok=True)


def fit_frames(src: Any, writer: Any, report: IngestReport) -> Callable[[dict[str, Any]], dict[str, Any]] | None:
    """A worker that started before the target held frames stored them at their own size: resize
    them to the target's on the copy (what an in-process ingest does while decoding), said once."""
    from irdp_data.images import resize_rgb

    want, have = writer.image_size("camera0_rgb"), None
    if "camera0_rgb" in src.arrays:
        height, width = src.arrays["camera0_rgb"].shape[1:3]
        have = (int(width), int(height))
    if want is None or have is None or want == have:
        return None
    logger.warning("warning: %s: camera frames are %dx%d, resized to the dataset's %dx%d", report.source, *have, *want)

    def fit(slab: dict[str, Any]) -> dict[str, Any]:
        import numpy as np

        slab["camera0_rgb"] = np.stack([resize_rgb(f, want) for f in slab["camera0_rgb"]])
        return slab

    return fit


def commit_staged(result: Result, stage: str | None, out: str | Path, root: dict[str, Any]) -> Result:
    """What a worker returned, (report, stage folder) or (error, None), committed into `out`; the
    stage is removed either way. A commit that fails is reported like a bad file."""
    if stage is None:
        return result
    try:
        return commit_stage(Path(stage), out, root, result)
    except IrdpError as err:
        return err
    finally:
        remove_stage(Path(stage))


def commit_stage(stage: Path, out: str | Path, root: dict[str, Any], report: IngestReport) -> IngestReport:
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
            logger.warning("warning: %s: %s", report.source, changed)
        copy_episode(src, 0, writer, transform=fit_frames(src, writer, report))
        episode = int(writer.attrs["n_episodes"]) - 1
    message = report.message.replace(f"episode {report.episode}", f"episode {episode}", 1)
    return dataclasses.replace(report, episode=episode, message=message)
