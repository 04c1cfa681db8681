"""Recordings to a synchronized Zarr dataset, one episode per input (`irdp-data ingest`).

The stages a recording flows through, one module each:

  streams   which topics feed the camera / wrench / pose streams; the source's size and sha256
  tf_chain  the TCP pose composed from /tf transforms
  feed      raw messages -> checked samples -> a StampCleaner per stream -> the GridSync grid
  decode    the grid's camera frames decoded and resized on worker threads
  rows      grid rows -> the contract's rows (wrench frames, stiffness, virtual target) -> episode
  report    the IngestReport, the stream checks and the sync report stored with each episode
  pipeline  one file -> one episode (ingest_file)
  batch     many files, one at a time or staged in worker processes (ingest_files)
  cli       `irdp-data ingest`: its options, the config they resolve to, and the run
"""

from irdp_data.ingest.batch import ingest_files
from irdp_data.ingest.cli import HELP, add_arguments, resolve_config, run
from irdp_data.ingest.pipeline import ingest_file
from irdp_data.ingest.report import IngestReport
from irdp_data.ingest.streams import StreamChoice, select_streams, source_digest, source_size

__all__ = [
    "HELP",
    "add_arguments",
    "run",
    "IngestReport",
    "StreamChoice",
    "ingest_file",
    "ingest_files",
    "resolve_config",
    "select_streams",
    "source_digest",
    "source_size",
]
