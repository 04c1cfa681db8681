"""Many recordings into one dataset on a Ray cluster (`irdp-data ingest … --ray [ADDRESS]`).

Each file is a Ray task running stages.py's `stage_worker`: it ingests the file into a private
one-episode stage dataset beside the target, on storage every node shares. The driver (this
process) is the only writer of the target: it commits the stages through stages.py's
`commit_stage` (the dataset's lock and journal) in the order the inputs were given, so the
result equals `--jobs 1` on the same inputs, and a worker that dies loses nothing committed.

Ray is optional (`pip install 'irdp[cluster]'`) and imported only here, only when asked for.
"""

from __future__ import annotations

import logging
import os
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from irdp_data.errors import IrdpError
from irdp_data.ingest.stages import Result, commit_staged, remove_stage, stage_worker
from irdp_data.ingest_config import IngestConfig

__all__ = ["LOCAL", "ClusterError", "commit_in_order", "ingest_on_ray"]

logger = logging.getLogger(__name__)

LOCAL = "local"  # --ray without an address: start a cluster on this machine
_INSTALL = "ray is not installed; install the cluster extra: pip install 'irdp[cluster]' (or pip install 'ray>=2.40')"

_Done = Callable[[Result, str], None]


class ClusterError(IrdpError):
    """Ray is missing or unreachable, or a task died on the cluster (a worker killed, a node lost)."""


def ingest_on_ray(
    paths: Sequence[str | os.PathLike],
    out: str | Path,
    cfg: IngestConfig,
    root: dict[str, Any],
    done: _Done,
    address: str,
) -> None:
    """Stage every file as a Ray task; commit the stages here in input order (see the module doc)."""
    ray = _import_ray()
    started = _connect(ray, address)
    try:
        cpus = int(ray.cluster_resources().get("CPU", 1))
        logger.info("ray: %d CPUs in the cluster; %d files, committed in input order into %s", cpus, len(paths), out)
        # max_retries: a task whose worker process died (killed, out of memory) runs once more;
        # a file that raises is not retried (its IrdpError comes back as the task's value).
        task = ray.remote(num_cpus=1, max_retries=1)(_stage_in_cwd)
        cwd, driver_pid = os.getcwd(), os.getpid()  # stages are owned by this driver, not a worker's raylet

        def submit(i: int, path: str) -> Any:
            return task.remote(cwd, path, str(out), cfg, i % max(1, cpus), driver_pid)

        def result(ref: Any, path: str) -> tuple[Result, str | None]:
            try:
                return ray.get(ref)
            except ray.exceptions.RayError as err:  # the task died, not the file: reported like a bad file
                return ClusterError(f"{path}: ingest task failed on the cluster: {_one_line(err)}"), None

        # Two tasks per CPU in flight: workers stay busy while the driver commits, and at most
        # that many finished stages wait on disk for the one ahead of them.
        commit_in_order([str(p) for p in paths], out, root, done, submit, result, window=2 * max(1, cpus))
    finally:
        if started:
            ray.shutdown()


def commit_in_order(
    paths: Sequence[str],
    out: str | Path,
    root: dict[str, Any],
    done: _Done,
    submit: Callable[[int, str], Any],
    result: Callable[[Any, str], tuple[Result, str | None]],
    window: int,
) -> None:
    """Keep `window` files staging ahead; commit each stage when all inputs before it are done.

    `submit(i, path)` starts staging input i and returns a handle; `result(handle, path)` waits
    for it: (report, stage folder) or (error, None), as `stage_worker` returns. When `done`
    raises (a bad file without skip_bad) the files already staging are waited for and their
    stages removed, so nothing is left beside the dataset.
    """
    pending: deque[tuple[str, Any]] = deque()
    todo = iter(enumerate(paths))

    def refill() -> None:
        for i, path in todo:
            pending.append((path, submit(i, path)))
            if len(pending) >= window:
                return

    refill()
    try:
        while pending:
            path, handle = pending[0]
            staged = result(handle, path)
            pending.popleft()
            refill()
            done(commit_staged(*staged, out, root), path)
    except IrdpError:
        for path, handle in pending:
            _, stage = result(handle, path)
            if stage is not None:
                remove_stage(Path(stage))
        raise


def _stage_in_cwd(
    cwd: str, path: str, target: str, cfg: IngestConfig, position: int, owner_pid: int
) -> tuple[Result, str | None]:
    """The Ray task: `stage_worker` from the driver's working directory, so relative inputs,
    the stage folder and the messages read as with --jobs 1 (this needs the shared filesystem
    mounted at the same path on every node)."""
    try:
        os.chdir(cwd)
    except OSError as err:
        return ClusterError(
            f"{path}: this node has no {cwd} ({err.strerror}); inputs and --out must be on a "
            "filesystem mounted at the same path on every node"
        ), None
    # No progress bars: Ray would interleave every worker's in the driver's output; the driver
    # prints a line per committed file instead.
    return stage_worker(path, target, cfg, position, progress=False, owner_pid=owner_pid)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ClusterError(f"--ray: {_INSTALL}") from None
    return ray


def _connect(ray: Any, address: str) -> bool:
    """Start a local cluster or join `address`; True when this call started the connection."""
    if ray.is_initialized():  # a caller (a notebook, a test) already connected
        return False
    # Workers on a local cluster inherit the driver's interpreter and environment; on other nodes
    # they run the Python the node's `ray start` ran, so the driver's PYTHONPATH goes with the job.
    env = {"PYTHONPATH": os.environ["PYTHONPATH"]} if os.environ.get("PYTHONPATH") else {}
    kwargs: dict[str, Any] = {"runtime_env": {"env_vars": env}, "include_dashboard": False}
    if address != LOCAL:
        _check_reachable(address)
    try:
        if address == LOCAL:
            ray.init(**kwargs)
        else:
            ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as err:
        raise ClusterError(f"--ray {address}: cannot connect to the Ray cluster: {_one_line(err)}") from None
    return True


def _check_reachable(address: str) -> None:
    """A HOST:PORT nobody listens on: say so now (ray.init would retry for minutes)."""
    import socket

    host, sep, port = address.rpartition(":")
    if not sep or "://" in address or not port.isdigit():
        return  # "auto", ray://…: Ray resolves these itself
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as err:
        raise ClusterError(
            f"--ray {address}: no Ray cluster answers there ({err.strerror or err}); "
            "start one with `ray start --head --port PORT` or pass --ray alone for a local one"
        ) from None


def _one_line(err: BaseException) -> str:
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    return " ".join(lines[-1:]) or type(err).__name__  # a RayTaskError's last line is the cause
