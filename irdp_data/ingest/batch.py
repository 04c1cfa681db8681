"""Many recordings into one dataset: one at a time, or in worker processes that each stage a
private one-episode dataset which is then committed into the target under its lock."""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from irdp_data.config import config_to_dict
from irdp_data.errors import ConfigError, IrdpError
from irdp_data.ingest.digest import digest_started
from irdp_data.ingest.stages import Result, commit_staged, stage_worker
from irdp_data.ingest_config import IngestConfig, with_dataset_settings

if TYPE_CHECKING:  # the pipeline (readers, the grid) loads in the functions, while the first input hashes
    from irdp_data.ingest.report import IngestReport

__all__ = ["ingest_files"]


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
    dataset, no guide to how `out` decodes: `with_dataset_settings`), and the root attributes a
    new `out` starts with."""
    cfg = with_dataset_settings(cfg, _stored_config(Path(out)))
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

    def add(self, result: Result, source: str) -> None:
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
    done: Callable[[Result, str], None],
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
                    result: Result = ingest_file(p, writer, cfg, progress=progress)
                except IrdpError as err:
                    result = err
                done(result, str(p))


def _ingest_in_workers(
    paths: list[str | Path],
    out: str | Path,
    cfg: IngestConfig,
    root: dict[str, Any],
    done: Callable[[Result, str], None],
) -> None:
    from concurrent.futures import ProcessPoolExecutor, as_completed  # here: only --jobs > 1 needs processes

    from irdp_data.ingest.decode import usable_cores
    from irdp_data.store import remove_stages

    jobs = max(1, min(cfg.jobs, len(paths), usable_cores()))  # more workers than files or cores only cost memory
    try:
        with ProcessPoolExecutor(max_workers=jobs, initializer=_exit_with_parent, initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(stage_worker, str(p), str(out), cfg, i % jobs): str(p) for i, p in enumerate(paths)}
            try:
                for fut in as_completed(futures):
                    done(commit_staged(*fut.result(), out, root), futures[fut])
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
