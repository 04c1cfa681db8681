"""What a source is: its size and sha256, the hash run on a side thread (hashlib and file reads
release the GIL, so it costs the ingest nothing but the other core's time).

Light to import on purpose: the first input's hash is started (`digest_started`) before the
ingest's heavy modules load (readers, the grid, zarr: ~0.15 s of one core), so it runs on the
other core meanwhile instead of beside the decoding.
"""

from __future__ import annotations

import contextlib
import hashlib
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

__all__ = ["digest_started", "hashing", "source_digest", "source_size"]

_prefetched: dict[Path, Future[tuple[str, int]]] = {}  # path -> its sha256, started by digest_started
_shared: set[Path] = set()  # prefetched paths handed to every `hashing` call, not only the first


def _source_files(path: Path) -> list[Path]:
    # regular files only: a FIFO or /dev/zero would block or never end (the reader refuses them)
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path] if path.is_file() else []


def source_size(path: str | Path) -> int:
    """Bytes of a file, or of all files of a bag directory."""
    return sum(f.stat().st_size for f in _source_files(Path(path)))


def source_digest(path: str | Path) -> tuple[str, int]:
    """(sha256 hex, size in bytes) of a file, or of a bag directory's files (names and contents)."""
    path = Path(path)
    files = _source_files(path)
    h = hashlib.sha256()
    size = 0
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode() + b"\0")
        with open(f, "rb") as fh:
            while chunk := fh.read(1 << 22):
                h.update(chunk)
                size += len(chunk)
    return h.hexdigest(), size


def hashing(path: Path) -> Future[tuple[str, int]]:
    """The source's (sha256, size): the hash `digest_started` began, else one begun now."""
    if path in _shared:
        return _prefetched[path]
    return _prefetched.pop(path, None) or _start(path)


def _start(path: Path) -> Future[tuple[str, int]]:
    """The hash on a side thread of its own (a 1.5 GB file takes ~1 s)."""
    hasher = ThreadPoolExecutor(max_workers=1, thread_name_prefix="irdp-sha256")
    digest = hasher.submit(source_digest, path)
    hasher.shutdown(wait=False)
    return digest


@contextlib.contextmanager
def digest_started(path: str | Path, shared: bool = False) -> Iterator[None]:
    """Within: the sha256 of a recording `ingest_file(path)` reads is started now, for `hashing`
    to hand over; `shared`: to every `hashing(path)` within, not only the first (a recording
    ingested segment by segment is hashed once). Forgotten on exit, used or not, so a file
    edited before a later ingest is hashed again."""
    path = Path(path)
    if path.exists():
        _prefetched[path] = _start(path)
        if shared:
            _shared.add(path)
    try:
        yield
    finally:
        _prefetched.pop(path, None)
        _shared.discard(path)
