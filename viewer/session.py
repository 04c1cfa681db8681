"""Where a visualisation goes: a native viewer, an `.rrd` file, or a web viewer on localhost.

- `spawn`: the SDK starts the native viewer and streams to it (needs a display).
- `save`: everything is written to an `.rrd` file; no viewer process, no network.
- `serve`: the recording is saved first, then the `rerun` CLI serves it to a browser with
  `--bind 127.0.0.1`: both its gRPC port and its web-viewer port listen on loopback only. (The
  SDK's own `serve_grpc` / `serve_web_viewer` bind 0.0.0.0 in rerun 0.41, so they are not used.)
  From a remote box, forward the ports: `ssh -L 9090:localhost:9090 -L 9876:localhost:9876 box`.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from irdp_data.errors import IrdpError

__all__ = ["APPLICATION_ID", "ViewerError", "record_to_file", "spawn_viewer", "rerun_cli_path", "serve_file"]

APPLICATION_ID = "irdp"
LOOPBACK = "127.0.0.1"


class ViewerError(IrdpError):
    """The viewer could not be started or the recording could not be written."""


def _stream(recording_id: str) -> Any:
    import rerun as rr

    # send_properties=False: no wall-clock start time in the file, so the same input gives the same data.
    return rr.RecordingStream(APPLICATION_ID, recording_id=recording_id, send_properties=False)


def record_to_file(path: str | Path, recording_id: str, blueprint: Any, log: Callable[[Any], None]) -> Path:
    """Run `log(rec)` with a stream that writes `path` (written beside it, then renamed: never half a file)."""
    path = Path(path)
    if path.suffix != ".rrd":
        raise ViewerError(f"{path}: expected a .rrd file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial-{os.getpid()}")
    rec = _stream(recording_id)
    try:
        rec.save(tmp, default_blueprint=blueprint)
        log(rec)
        rec.flush()
        rec.disconnect()
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def spawn_viewer(recording_id: str, blueprint: Any, log: Callable[[Any], None]) -> None:
    """Start the native viewer and stream to it."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewerError("no display to open the viewer on: use --save FILE.rrd, --serve or --png FILE.png")
    rec = _stream(recording_id)
    rec.spawn(default_blueprint=blueprint)
    log(rec)
    rec.flush()


def rerun_cli_path() -> str:
    """The `rerun` binary shipped with rerun-sdk (RERUN_CLI_PATH overrides, as in the SDK)."""
    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    import rerun_cli

    bundled = Path(rerun_cli.__file__).parent / "rerun"
    if bundled.is_file():
        return str(bundled)
    found = shutil.which("rerun")
    if found is None:
        raise ViewerError("the rerun binary is missing: reinstall rerun-sdk")
    return found


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the parent dies, even by SIGKILL (no orphaned server)."""
    import ctypes

    pr_set_pdeathsig = 1
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


def serve_file(rrd_path: str | Path, grpc_port: int, web_port: int) -> subprocess.Popen[bytes]:
    """Start `rerun --serve-web` on loopback for one file; the caller waits on and ends the process."""
    cmd = [
        rerun_cli_path(),
        "--serve-web",
        "--bind",
        LOOPBACK,
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
        str(rrd_path),
    ]
    try:
        on_linux = sys.platform.startswith("linux")
        return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent if on_linux else None)
    except OSError as err:
        raise ViewerError(f"cannot start the rerun web viewer: {err}") from None
