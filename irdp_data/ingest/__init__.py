"""Recordings to a synchronized Zarr dataset, one episode per input (`irdp-data ingest`).

The stages a recording flows through, one module each:

  digest    the source's size and sha256, hashed on a side thread (started before the rest loads)
  streams   which topics feed the camera / wrench / pose streams
  tf_chain  the TCP pose composed from /tf transforms
  feed      raw messages -> checked samples -> a StampCleaner per stream -> the GridSync grid
  decode    the grid's camera frames decoded and resized on worker threads
  rows      grid rows -> the contract's rows (wrench frames, stiffness, virtual target) -> episode
  report    the IngestReport, the stream checks and the sync report stored with each episode
  pipeline  one file -> one episode (ingest_file)
  batch     many files, one at a time or staged in worker processes (ingest_files)
  cli       `irdp-data ingest`: its options, the config they resolve to, and the run
"""

from __future__ import annotations

import importlib
from typing import Any

# name -> its module, imported on first use: `irdp-data ingest` loads the pipeline only after
# its first input's hash has started (digest.py)
_WHERE = {
    "HELP": "cli",
    "add_arguments": "cli",
    "run": "cli",
    "resolve_config": "cli",
    "IngestReport": "report",
    "StreamChoice": "streams",
    "ingest_file": "pipeline",
    "ingest_files": "batch",
    "select_streams": "streams",
    "source_digest": "digest",
    "source_size": "digest",
}
__all__ = list(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
