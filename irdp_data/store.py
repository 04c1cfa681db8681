"""The Zarr v3 episode store: the keys, trailing shapes and dtypes of `CONTRACT` (docs/ingest.md,
"What is stored").

Layout follows diffusion_policy's ReplayBuffer: time-major arrays in `data/`, episodes
concatenated, `meta/episode_ends` cumulative and exclusive.

Atomicity. Every chunk and metadata write of zarr's LocalStore is a write-to-temp + rename, so a
single write never tears. An episode append touches many files, so it runs under a journal:
  1. take the dataset's exclusive lock (a `fcntl` lock on `.<name>.lock` beside the dataset);
  2. write `.irdp_journal.json` (atomic) with every array's shape and the root attributes;
  3. grow the arrays and write the new rows (old rows keep their values: the edge chunk is
     rewritten whole with the old values in it; frame chunks are written on a side thread,
     `_FrameFiles`, all of them finished before 4 and before any rollback);
  4. append to `meta/episode_ends`;
  5. replace the root attributes (which hold `n_episodes`) in one atomic rename: this is the
     commit point, the instant readers see the episode;
  6. delete the journal (housekeeping).
A writer that finds a journal looks at `n_episodes`: still the journal's count (a crash before
5) and it shrinks every array back to the recorded shape and restores the attributes, which
leaves the dataset exactly as before that episode; one more (a crash between 5 and 6) and the
episode is committed: it only deletes the journal and leftover temporary files. Recovery never
undoes a committed episode. Readers take no lock: they trust `attrs["n_episodes"]` and read only
the rows of the first `n_episodes` episodes, so they never see a half-written one.

A dataset that does not exist yet is built in a temporary folder beside the target and renamed
into place at its first commit, so a crash during the first episode leaves nothing behind (and
its frame chunk files, which no reader can see there, are written in place, not to temp + rename).

zarr is loaded when a dataset is first opened or written, not with this module (`irdp-data
--help` does not need it).

Leftovers of crashed or interrupted writers (temporary folders of new datasets, `--jobs` stage
datasets of a process that is gone, their lock files) are removed by the next writer; a lock
file is deleted by its holder on release. Before each slab of rows the free space is checked
against the slab's size and a reserve for the commit or the rollback: a disk too full for the
episode is a StorageError (one line) while the dataset can still be rolled back. A file system
error (disk full) is a StorageError too, and what can be rolled back is.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import shutil
import uuid
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.errors import DatasetError, StorageError
from irdp_data.leftovers import owned_name, remove_stale
from irdp_data.zarr_codecs import ENDS_CODECS, IMAGE_CODECS, lowdim_codecs

__all__ = [
    "FORMAT_VERSION",
    "CONTRACT",
    "Dataset",
    "DatasetWriter",
    "EpisodeWriter",
    "open_dataset",
    "copy_episode",
    "stage_name",
    "remove_stages",
]

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
_JOURNAL = ".irdp_journal.json"

# key -> (trailing shape, dtype); None in the trailing shape means "fixed by the first episode".
CONTRACT: dict[str, tuple[tuple[int | None, ...], str]] = {
    "timestamp": ((), "float64"),
    "camera0_rgb": ((None, None, 3), "uint8"),
    "tcp_pos": ((3,), "float32"),
    "tcp_quat": ((4,), "float32"),
    "wrench_tcp": ((6,), "float32"),
    "wrench_world": ((6,), "float32"),
    "stiffness": ((), "float32"),
    "virtual_target": ((3,), "float32"),
}
_LOWDIM_CHUNK_ROWS = 4096
_ENDS_CHUNK_ROWS = 65536  # meta/episode_ends


def _layout(trailing: tuple[int, ...], dtype: np.dtype) -> tuple[tuple[int, ...], tuple[dict[str, Any], ...]]:
    """(chunk shape, codecs) of a data array with rows of shape `trailing`: images (rows H, W, 3)
    one frame a chunk, the rest _LOWDIM_CHUNK_ROWS rows a chunk."""
    if len(trailing) == 3:
        return (1, *trailing), IMAGE_CODECS
    return (_LOWDIM_CHUNK_ROWS, *trailing), lowdim_codecs(dtype.itemsize)


def _frame_codec() -> Any:
    """The numcodecs codec zarr builds from IMAGE_CODECS' last entry."""
    from numcodecs import Blosc

    config = dict(IMAGE_CODECS[-1]["configuration"])
    return Blosc.from_config({**config, "shuffle": Blosc.NOSHUFFLE})


def _zarr() -> Any:
    import zarr

    return zarr


def _frames_writable(arr: Any, root: Path) -> bool:
    """An image array of ours (one uint8 frame per chunk, the image codec) on a local folder."""
    return (
        arr.ndim == 4
        and arr.dtype == np.uint8
        and arr.chunks == (1,) + arr.shape[1:]
        and tuple(arr.metadata.to_dict()["codecs"]) == IMAGE_CODECS
        and (root / arr.path / "zarr.json").is_file()
    )


def _write_frames(
    folder: Path, key: Callable[[tuple[int, ...]], str], row0: int, pieces: list[np.ndarray], atomic: bool = True
) -> None:
    """Write whole one-frame chunks as zarr would (blosc lz4 of the raw bytes, write-to-temp +
    rename), without zarr's per-chunk asyncio round trips (~1 ms of GIL time per frame, as much
    as decoding the JPEG). tests/data/test_ingest_fast.py checks the bytes match zarr's.
    `folder`: the array's; `key`: its chunk key encoding. `pieces`: the rows in parts of
    (n, H, W, 3), written in turn (no concatenation). Not `atomic`: written in place, for a new
    dataset's private folder, which nobody reads before its first commit and a crash leaves for
    removal whole (~25 % of the files' CPU)."""
    codec = _frame_codec()
    tail = (0, 0, 0)
    made: set[Path] = set()
    row = row0
    for piece in pieces:
        for frame in piece:
            path = folder / key((row,) + tail)
            row += 1
            if path.parent not in made:
                path.parent.mkdir(parents=True, exist_ok=True)
                made.add(path.parent)
            data = codec.encode(np.ascontiguousarray(frame))
            if not atomic:
                path.write_bytes(data)
                continue
            tmp = path.with_name(f"{path.name}.{uuid.uuid4().hex}.partial")
            tmp.write_bytes(data)
            os.replace(tmp, path)


class _FrameFiles:
    """The frame chunk files written on a side thread, one slab behind the rows: the writes
    (mostly system calls, GIL-free) overlap the next slab's reading and decoding instead of
    holding up the thread that feeds the decoders. At most one slab is in flight (memory stays
    that of a double buffer); `wait` is called before the commit point and before a rollback,
    so the journal's order of operations holds; a write's error (disk full) is raised there."""

    def __init__(self) -> None:
        self._pool: Any = None
        self._pending: list[Any] = []

    def submit(
        self, folder: Path, key: Callable[[tuple[int, ...]], str], row0: int, pieces: list[np.ndarray], atomic: bool
    ) -> None:
        self.wait()  # the previous slab first: one in flight
        if self._pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="irdp-frame-files")
        self._pending.append(self._pool.submit(_write_frames, folder, key, row0, pieces, atomic))

    def wait(self, raise_errors: bool = True) -> None:
        pending, self._pending = self._pending, []
        errors = [f.exception() for f in pending]
        first = next((e for e in errors if e is not None), None)
        if first is not None and raise_errors:
            raise first

    def close(self) -> None:
        self.wait(raise_errors=False)
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


def _lock_path(path: Path) -> Path:
    return path.parent / f".{path.name}.lock"


def _take_lock(path: Path, target: Path) -> Any:
    """The open lock file `path`, held exclusively. Its holder deletes it on release
    (`_release_lock`), so lock files do not pile up; a waiter that was given the lock of a file
    deleted meanwhile tries again on the one now at `path`."""
    said = False
    while True:
        lock = open(path, "a+")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if not said:
                logger.info("waiting for another writer of %s ...", target)
                said = True
            fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            now = os.stat(path)
        except FileNotFoundError:
            now = None
        held = os.fstat(lock.fileno())
        if now is not None and (now.st_ino, now.st_dev) == (held.st_ino, held.st_dev):
            return lock
        lock.close()


def _release_lock(lock: Any, path: Path) -> None:
    path.unlink(missing_ok=True)  # still held: nobody can be given this file's lock after it
    fcntl.flock(lock, fcntl.LOCK_UN)
    lock.close()


def stage_name(target: Path, owner_pid: int) -> Path:
    """A private stage dataset beside `target` for a `--jobs` worker, named after the ingest
    process that owns it, so a later writer can tell a live one from a killed one's leftover."""
    return target.parent / f".{target.name}.stage-{owner_pid}-{uuid.uuid4().hex[:8]}"


def remove_stages(target: Path, owner_pid: int | None = None) -> None:
    """Remove stage datasets beside `target` (with their temporary folders and lock files): those
    of `owner_pid`, or with None those whose owner process is gone."""
    for prefix in (f".{target.name}.stage", f"..{target.name}.stage"):
        remove_stale(target.parent, prefix, owner_pid)


def _stored_n_episodes(path: Path) -> int:
    """`n_episodes` as a reader sees it now (the root zarr.json on disk, not a cached copy)."""
    return int(json.loads((path / "zarr.json").read_text())["attributes"].get("n_episodes", 0))


def _atomic_write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(f"{path.name}.{uuid.uuid4().hex}.partial")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True))
    os.replace(tmp, path)


# --------------------------------------------------------------------------------------------
# Reading


@dataclass
class Dataset:
    """Read side: committed episodes only. `arrays` maps key -> zarr array (unsliced)."""

    path: Path
    group: Any
    arrays: dict[str, Any]
    episode_ends: np.ndarray
    attrs: dict[str, Any]

    @property
    def n_episodes(self) -> int:
        return int(len(self.episode_ends))

    @property
    def n_steps(self) -> int:
        return int(self.episode_ends[-1]) if len(self.episode_ends) else 0

    @property
    def keys(self) -> list[str]:
        return sorted(self.arrays)

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(np.concatenate([[0], self.episode_ends]))

    def episode_slice(self, index: int) -> slice:
        if not -self.n_episodes <= index < self.n_episodes:
            raise DatasetError(f"{self.path}: episode {index} out of range, dataset has {self.n_episodes}")
        index %= self.n_episodes
        start = 0 if index == 0 else int(self.episode_ends[index - 1])
        return slice(start, int(self.episode_ends[index]))

    def episode(self, index: int, keys: list[str] | None = None) -> dict[str, np.ndarray]:
        """All rows of one episode as numpy arrays (images included unless `keys` says otherwise)."""
        sl = self.episode_slice(index)
        return {k: np.asarray(self.arrays[k][sl]) for k in (keys or self.keys)}

    def episode_info(self, index: int) -> dict[str, Any]:
        """Provenance of one episode: source, sha256, topics, rates, sync report."""
        return self.attrs["episodes"][index]


def open_dataset(path: str | Path) -> Dataset:
    path = Path(path)
    if not (path / "zarr.json").is_file():
        raise DatasetError(f"{path}: not an irdp dataset (no zarr.json)")
    group = _zarr().open_group(store=str(path), mode="r")
    attrs = dict(group.attrs)
    if attrs.get("irdp_format_version") is None:
        raise DatasetError(f"{path}: not an irdp dataset (no irdp_format_version attribute)")
    n_episodes = int(attrs.get("n_episodes", 0))
    arrays = {name: arr for name, arr in group["data"].arrays()} if "data" in group else {}
    ends = np.asarray(group["meta/episode_ends"][:n_episodes], dtype=np.int64) if n_episodes else np.zeros(0, np.int64)
    return Dataset(path=path, group=group, arrays=arrays, episode_ends=ends, attrs=attrs)


# --------------------------------------------------------------------------------------------
# Writing


# Arrays with rows smaller than this (everything but images) are written every
# _SMALL_FLUSH_ROWS rows rather than every flush_rows: each write of one is a zarr resize plus a
# read-modify-write of its edge chunk (~1.5 ms), a tenth of an ingest's CPU when done per 64 rows.
_SMALL_ROW_BYTES = 4096
_SMALL_FLUSH_ROWS = 1024
# Frame arrays are resized this many rows ahead of the rows written (each resize is a metadata
# write through zarr's event loop, costly in wall time on a busy machine); rollback and commit
# resize them back, and no frame file lies past the rows written.
_FRAME_GROW_ROWS = 512
# Room kept free for the commit's or the rollback's metadata files (temp file + rename each).
_RESERVE_BYTES = 256 << 10
_RESERVE_FILES = 64
_FRAME_SIZE_MARGIN = 1.25  # later frames may compress less well than the one measured


def _shrink_shape(arr: Any, shape: tuple[int, ...]) -> None:
    """Shrink `arr`'s shape without deleting chunks: no file lies past the rows written, and zarr's
    resize would try to delete every grown-ahead row's chunk (~0.1 s an episode)."""
    from zarr.core.sync import sync

    sync(arr.async_array.resize(shape, delete_outside_chunks=False))


def _room_needed(slab: Mapping[str, list[np.ndarray]], n_rows: int, block_bytes: int) -> tuple[int, int]:
    """(bytes, files) that writing `n_rows` rows like `slab`'s may take: a frame file as large as
    the slab's first frame compresses to (with a margin), other arrays' rows raw with one chunk
    rewritten beside its old copy (temp file + rename), each file rounded up by a block."""
    n_bytes = n_files = 0
    for parts in slab.values():
        row_bytes = parts[0][:1].nbytes
        if parts[0].ndim == 4:
            packed = min(len(_frame_codec().encode(np.ascontiguousarray(parts[0][0]))) * _FRAME_SIZE_MARGIN, row_bytes)
            n_bytes, n_files = n_bytes + n_rows * (int(packed) + 16 + block_bytes), n_files + n_rows
        else:
            chunks = -(-n_rows // _LOWDIM_CHUNK_ROWS) + 1
            n_bytes += (n_rows + _LOWDIM_CHUNK_ROWS) * row_bytes + chunks * block_bytes
            n_files += chunks
    return n_bytes, n_files


@dataclass
class EpisodeWriter:
    """Buffers rows and flushes them in slabs past the committed end. Created by DatasetWriter."""

    writer: DatasetWriter
    start_row: int
    flush_rows: int = 64
    provenance: dict[str, Any] = field(default_factory=dict)  # may be completed until the commit
    expected_rows: int = 0  # the episode's length as the caller estimates it (0: unknown)
    n_rows: int = 0  # rows written for every array
    _buffer: dict[str, list[np.ndarray]] = field(default_factory=dict)
    _buffered: int = 0  # rows appended since the last flush of the large arrays
    _buffered_bytes: int = 0
    _written: dict[str, int] = field(default_factory=dict)  # key -> rows written

    def append(self, rows: Mapping[str, np.ndarray | list[np.ndarray]]) -> None:
        """Append rows (each value (n, ...) with the same n) for the contract's keys. A value may
        also be a list of parts (n_i, ...) adding up to n rows, kept as they are: the ingest's
        frames, one (1, H, W, 3) view each, reach the frame files without being copied."""
        parts = {k: v if isinstance(v, list) else [np.asarray(v)] for k, v in rows.items()}
        lengths = {k: sum(len(part) for part in v) for k, v in parts.items()}
        if len(set(lengths.values())) != 1:
            raise DatasetError(f"{self.writer.path}: rows of unequal length {lengths}")
        for key, value in parts.items():
            self._buffer.setdefault(key, []).extend(value)
            self._buffered_bytes += sum(part.nbytes for part in value)
        self._buffered += next(iter(lengths.values()))
        if self._buffered >= self.flush_rows:
            self.flush(final=False)

    def flush(self, final: bool = True) -> None:
        """Write buffered rows; final=False leaves small arrays buffered until they hold
        _SMALL_FLUSH_ROWS rows (when the episode also has large ones: images). final: every
        frame file is on disk on return, also those of a slab an earlier flush wrote."""
        if any(self._buffer.values()):
            self._write_buffered(final)
        if final:
            self.writer._frame_files.wait()

    def _write_buffered(self, final: bool) -> None:
        # key -> the buffered parts; concatenated where zarr writes them, not for frame files
        slab = {k: v for k, v in self._buffer.items() if v}
        n_rows = {k: sum(len(part) for part in v) for k, v in slab.items()}
        if not final:
            large = {k for k, v in slab.items() if v[0][:1].nbytes >= _SMALL_ROW_BYTES}
            if large:
                slab = {k: v for k, v in slab.items() if k in large or n_rows[k] >= _SMALL_FLUSH_ROWS}
        rows0 = {k: self.start_row + self._written.get(k, 0) for k in slab}
        # room for this slab, and for the rest of the episode where its length is known
        self.writer._check_room(slab, max(max(n_rows.values()), self.expected_rows - self.n_rows))
        self.writer._write_rows(rows0, slab, all_keys=set(self._buffer))
        for k in slab:
            self._written[k] = self._written.get(k, 0) + n_rows[k]
            self._buffer[k] = []
        self.n_rows = min(self._written.get(k, 0) for k in self._buffer)
        self._buffered = 0
        self._buffered_bytes = sum(a.nbytes for v in self._buffer.values() for a in v)


class DatasetWriter:
    """Exclusive, journaled writer. Use as a context manager:

    with DatasetWriter(path) as ds:
        if not ds.has_source(sha):
            with ds.episode({"source": ..., "sha256": sha, ...}) as ep:
                ep.append({...})
    """

    def __init__(self, path: str | Path, root_attrs: Mapping[str, Any] | None = None) -> None:
        self.target = Path(path)
        self._root_attrs_init = dict(root_attrs or {})
        self._lock_file = None
        self.path = self.target  # where writes go; a temp folder until the first commit
        self._group: Any = None  # opened at its first use (and again where the first commit moved it)
        self._arrays: dict[str, Any] | None = None  # the data arrays, listed once an episode
        self._frame_files = _FrameFiles()

    @property
    def group(self) -> Any:
        """The dataset's zarr group, opened at its first use."""
        if self._group is None:
            self._group = _zarr().open_group(store=str(self.path), mode="a")
        return self._group

    # -- lock and recovery ---------------------------------------------------------------
    def __enter__(self) -> DatasetWriter:
        if self.target.exists() and not self.target.is_dir():
            raise DatasetError(f"{self.target}: exists and is not a folder (a dataset is a folder)")
        try:
            self.target.parent.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, NotADirectoryError):
            raise DatasetError(f"{self.target}: a parent of the dataset is not a folder") from None
        self._lock_file = _take_lock(_lock_path(self.target), self.target)
        try:
            self._open()
        except BaseException:
            self.__exit__()
            raise
        return self

    def _open(self) -> None:
        """Under the lock: clean up after crashed writers, then open the dataset or start a new one."""
        self._clean_stale_temp_dirs()
        if (self.target / "zarr.json").is_file():
            self.path = self.target
            if self.group.attrs.get("irdp_format_version") is None:
                raise DatasetError(f"{self.target}: exists but is not an irdp dataset")
            self._recover()
        elif self.target.exists() and any(self.target.iterdir()):
            raise DatasetError(f"{self.target}: exists, is not empty and is not a Zarr dataset")
        else:
            self.path = owned_name(self.target.parent, f".{self.target.name}.tmp")
            self.path.mkdir()
            self.group.attrs.put(
                {"irdp_format_version": FORMAT_VERSION, "n_episodes": 0, "episodes": [], **self._root_attrs_init}
            )
            self.group.require_group("data")
            self.group.require_group("meta")

    def __exit__(self, *exc: object) -> None:
        self._frame_files.close()
        if self.path != self.target and self.path.exists():
            shutil.rmtree(self.path, ignore_errors=True)  # nothing was committed
        if self._lock_file is not None:
            _release_lock(self._lock_file, _lock_path(self.target))
            self._lock_file = None

    def _clean_stale_temp_dirs(self) -> None:
        """Temporary folders of new datasets, and stage datasets, of processes that are gone."""
        remove_stale(self.target.parent, f".{self.target.name}.tmp")
        if ".stage-" not in self.target.name:
            remove_stages(self.target)

    def _recover(self) -> None:
        journal_path = self.path / _JOURNAL
        if not journal_path.exists():
            # a crash while writing the journal or the root attributes leaves a temp file at the root only
            for partial in self.path.glob("*.partial"):
                partial.unlink(missing_ok=True)
            return
        try:
            journal = json.loads(journal_path.read_text())
        except ValueError:  # the journal is written atomically, so this is not our crash
            raise DatasetError(f"{journal_path}: unreadable journal; the dataset needs a look by hand") from None
        if _stored_n_episodes(self.path) > journal["n_episodes"]:
            # the commit point (the attributes) was passed: the episode is committed, keep it
            logger.warning("warning: %s: finishing the commit of an episode a crashed ingest left", self.path)
            self._remove_leftovers()
            return
        logger.warning("warning: %s: rolling back an episode a crashed or failed writer left half-written", self.path)
        self._rollback(journal)

    def _remove_leftovers(self) -> None:
        for partial in self.path.rglob("*.partial"):
            partial.unlink(missing_ok=True)
        (self.path / _JOURNAL).unlink(missing_ok=True)

    def _rollback(self, journal: dict[str, Any]) -> None:
        """Back to the journal's state; a file system error (disk full) mid-way is a StorageError
        (readers still see only committed episodes: `n_episodes` was not advanced, and the next
        writer finishes the rollback from the journal, which is left in place for it)."""
        try:
            self._undo(journal)
        except OSError as err:
            for partial in self.path.rglob("*.partial"):  # free what we can
                partial.unlink(missing_ok=True)
            raise StorageError(
                f"{self.target}: could not roll back the episode ({err.strerror or err}); committed episodes are "
                "intact and the next ingest finishes the rollback"
            ) from None

    def _undo(self, journal: dict[str, Any]) -> None:
        self._arrays = None
        # the largest rows first: deleting their chunks frees room for the other arrays' metadata
        for name, arr in sorted(self.group["data"].arrays(), key=lambda item: -int(np.prod(item[1].shape[1:]))):
            if name in journal["shapes"]:
                arr.resize(tuple(journal["shapes"][name]))
            else:
                del self.group[f"data/{name}"]
        if "episode_ends" in self.group["meta"]:
            self.group["meta/episode_ends"].resize((journal["n_episodes"],))
        self.group.attrs.put(journal["attrs"])
        self._remove_leftovers()

    # -- queries -------------------------------------------------------------------------
    @property
    def attrs(self) -> dict[str, Any]:
        return dict(self.group.attrs)

    def image_size(self, key: str) -> tuple[int, int] | None:
        """(width, height) of the image array `key` as stored, None when there is none yet."""
        data = self.group["data"] if "data" in self.group else None
        if data is None or key not in data or data[key].ndim != 4:
            return None
        height, width = data[key].shape[1:3]
        return int(width), int(height)

    def has_source(self, sha256: str) -> bool:
        return any(ep.get("sha256") == sha256 for ep in self.attrs["episodes"])

    def _n_rows(self) -> int:
        n_episodes = int(self.attrs["n_episodes"])
        return int(self.group["meta/episode_ends"][n_episodes - 1]) if n_episodes else 0

    # -- the episode transaction ---------------------------------------------------------
    @contextlib.contextmanager
    def episode(
        self, provenance: Mapping[str, Any], flush_rows: int = 64, expected_rows: int = 0
    ) -> Iterator[EpisodeWriter]:
        """Open one episode; it is committed when the block exits normally, rolled back otherwise.

        `ep.provenance` starts as a copy of `provenance`; what the block adds to it (e.g. a sync
        report known only at the end) is stored with the episode. `expected_rows` (an estimate
        of its length) lets a disk too small for the whole episode refuse it at its first rows.
        """
        attrs = self.attrs
        journal = {
            "n_episodes": int(attrs["n_episodes"]),
            "shapes": {n: list(a.shape) for n, a in self.group["data"].arrays()},
            "attrs": attrs,
        }
        _atomic_write_json(self.path / _JOURNAL, journal)
        self._arrays = None
        ep = EpisodeWriter(
            writer=self,
            start_row=self._n_rows(),
            flush_rows=flush_rows,
            provenance=dict(provenance),
            expected_rows=expected_rows,
        )
        try:
            yield ep
            ep.flush()
            if ep.n_rows == 0:
                raise DatasetError(f"{provenance.get('source', self.target)}: episode has no rows")
            self._commit(ep, ep.provenance, journal)
        except BaseException as err:
            self._frame_files.wait(raise_errors=False)  # no write may land after the rollback
            if _stored_n_episodes(self.path) > journal["n_episodes"]:
                raise  # failed after the commit point: the episode stays (housekeeping is redone later)
            self._rollback(journal)
            if isinstance(err, OSError):
                raise StorageError(
                    f"{self.target}: writing the episode failed ({err.strerror or err}); the dataset is as it was"
                ) from None
            raise

    def _check_room(self, slab: Mapping[str, list[np.ndarray]], n_rows: int) -> None:
        """A StorageError, before anything is written, when the file system has no room for
        `n_rows` more rows like `slab`'s and the reserve the rollback needs."""
        st = os.statvfs(self.path)
        n_bytes, n_files = _room_needed(slab, n_rows, st.f_frsize)
        free_bytes, need_bytes = st.f_bavail * st.f_frsize, n_bytes + _RESERVE_BYTES
        if free_bytes < need_bytes or (st.f_files > 0 and st.f_favail < n_files + _RESERVE_FILES):
            raise StorageError(
                f"{self.target}: not enough free space for the episode ({free_bytes / 2**20:.1f} MiB and"
                f" {st.f_favail} files free, {n_rows} more rows need up to {need_bytes / 2**20:.1f} MiB and"
                f" {n_files + _RESERVE_FILES} files); the dataset is as it was"
            )

    def _write_rows(
        self,
        row0: int | Mapping[str, int],
        slab: Mapping[str, np.ndarray | list[np.ndarray]],
        all_keys: set[str] | None = None,
    ) -> None:
        """Write `slab` (key -> rows, or a list of parts of them) at row `row0` (or row0[key]);
        `all_keys` are the episode's keys. Frame files may still be being written on return
        (`_frame_files.wait()`)."""
        keys = set(slab) if all_keys is None else all_keys
        if self._arrays is None:  # listed once an episode: each listing is a zarr round trip per array
            self._arrays = dict(self.group["data"].arrays())
        existing = self._arrays
        self._check_keys(set(existing), keys, committed=int(self.group.attrs["n_episodes"]) > 0)
        for key, value in slab.items():
            parts = value if isinstance(value, list) else [value]
            n = sum(part.shape[0] for part in parts)
            r0 = row0 if isinstance(row0, int) else row0[key]
            arr = existing.get(key)
            if arr is None:
                arr = existing[key] = self._create_array(key, parts[0])
            for part in parts:
                if arr.shape[1:] != part.shape[1:]:
                    raise DatasetError(
                        f"{self.target}: {key} rows have shape {part.shape[1:]}, dataset has {arr.shape[1:]}"
                    )
            if arr.shape[0] < r0 + n:  # frames: grown ahead (a metadata write each), trimmed at the commit
                arr.resize((r0 + n + (_FRAME_GROW_ROWS if arr.ndim == 4 else 0),) + arr.shape[1:])
            parts = [part.astype(arr.dtype, copy=False) for part in parts]
            if _frames_writable(arr, self.path):
                key_of = arr.metadata.encode_chunk_key
                self._frame_files.submit(self.path / arr.path, key_of, r0, parts, atomic=self.path == self.target)
                continue
            value = parts[0] if len(parts) == 1 else np.concatenate(parts)
            # write_empty_chunks: skip zarr's per-chunk "all fill value?" test (a full-size compare
            # and allocation per chunk); the stored values are the same.
            arr = arr.with_config({"write_empty_chunks": True})
            arr[r0 : r0 + n] = value

    def _check_keys(self, existing: set[str], keys: set[str], committed: bool) -> None:
        if existing - keys or (committed and keys != existing):
            raise DatasetError(
                f"{self.target}: episode has arrays {sorted(keys)}, dataset has {sorted(existing)}"
                " (e.g. a --no-camera episode into a dataset with images)"
            )

    def _row_spec(self, key: str, value: np.ndarray) -> tuple[tuple[int, ...], np.dtype]:
        """(row shape, dtype) an array `key` gets from its first rows: CONTRACT's, checked."""
        trailing, dtype = CONTRACT.get(key, (value.shape[1:], str(value.dtype)))
        if len(trailing) != value.ndim - 1 or any(t is not None and t != s for t, s in zip(trailing, value.shape[1:])):
            raise DatasetError(f"{self.target}: {key} expects rows of shape {trailing}, got {value.shape[1:]}")
        return tuple(value.shape[1:]), np.dtype(dtype)

    def _create_array(self, key: str, value: np.ndarray) -> Any:
        _, dtype = self._row_spec(key, value)
        chunks, codecs = _layout(value.shape[1:], dtype)
        return self.group.create_array(
            f"data/{key}",
            shape=(0,) + value.shape[1:],
            dtype=dtype,
            chunks=chunks,
            compressors=codecs[-1],
            # flat chunk files ("c.17.0.0.0"): the default nests a folder per index, three
            # mkdirs per stored frame, which cost more than compressing it.
            chunk_key_encoding={"name": "default", "separator": "."},
        )

    def _commit(self, ep: EpisodeWriter, provenance: dict[str, Any], journal: dict[str, Any]) -> None:
        n_episodes = journal["n_episodes"]
        provenance["n_steps"] = ep.n_rows
        attrs = journal["attrs"]
        attrs = {**attrs, "n_episodes": n_episodes + 1, "episodes": [*attrs["episodes"], provenance]}
        for arr in (self._arrays or {}).values():  # the rows an array was grown by ahead
            if arr.shape[0] > ep.start_row + ep.n_rows:
                _shrink_shape(arr, (ep.start_row + ep.n_rows,) + arr.shape[1:])
        if "episode_ends" not in self.group["meta"]:
            self.group.create_array(
                "meta/episode_ends", shape=(0,), dtype="int64", chunks=(_ENDS_CHUNK_ROWS,), compressors=ENDS_CODECS[-1]
            )
        ends = self.group["meta/episode_ends"]
        ends.resize((n_episodes + 1,))
        ends[n_episodes] = ep.start_row + ep.n_rows
        self.group.attrs.put(attrs)
        (self.path / _JOURNAL).unlink()
        if self.path != self.target:  # first commit of a new dataset: move it into place
            if self.target.exists():
                self.target.rmdir()  # an empty folder the user made
            os.replace(self.path, self.target)
            self.path = self.target
            self._group = self._arrays = None  # opened where they are now at their next use

    def set_root_attrs(self, **values: Any) -> None:
        """Dataset-wide attributes (e.g. the stiffness parameters); only outside an episode."""
        self.group.attrs.put({**self.attrs, **values})


def copy_episode(
    src: Dataset,
    index: int,
    writer: DatasetWriter,
    slab_rows: int = 256,
    *,
    provenance: Mapping[str, Any] | None = None,
    transform: Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]] | None = None,
    rows: slice | None = None,
) -> None:
    """Append episode `index` of `src` to `writer` as one new episode, in slabs (memory stays flat).

    Used by parallel ingests: each worker builds its episode in a private dataset, and the copy
    into the shared one is the only part that holds the lock; and by the dataset operations
    (irdp_data/dataset_ops.py), which may give the new episode's `provenance` (default: the
    source's) and a row-wise `transform` of each slab (key -> rows, e.g. recomputed stiffness);
    `rows` (a slice within the episode) copies only part of it (a trimmed segment).
    """
    from irdp_data.raw_wrench import copy_raw

    sl = src.episode_slice(index)
    if rows is not None:
        start, stop, _ = rows.indices(sl.stop - sl.start)
        sl = slice(sl.start + start, sl.start + stop)
    prov = provenance if provenance is not None else src.episode_info(index)
    with writer.episode(prov, flush_rows=slab_rows, expected_rows=sl.stop - sl.start) as ep:
        for row in range(sl.start, sl.stop, slab_rows):
            stop = min(row + slab_rows, sl.stop)
            slab = {k: np.asarray(arr[row:stop]) for k, arr in src.arrays.items()}
            ep.append(transform(slab) if transform is not None else slab)
        ep.provenance.pop("n_steps", None)  # recounted at the commit
        rate_hz = float((src.attrs.get("ingest_config") or {}).get("rate_hz") or 10.0)
        copy_raw(src, index, writer, ep, sl if rows is not None else None, 1.0 / rate_hz)  # raw-rate wrench, if kept
