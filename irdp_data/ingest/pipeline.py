"""One recording -> one new episode: the per-file pipeline.

open the recording -> select_streams -> Feeder (checks, StampCleaner per stream) -> GridSync ->
RowWriter (physics, frames decoded on threads) -> the episode, committed whole or rolled back.
A source whose sha256 is already in the dataset is skipped.
"""

from __future__ import annotations

import logging
import time
import warnings as warnings_module
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from irdp_data.config import config_to_dict
from irdp_data.errors import DatasetError, MissingStreamError, TimestampError
from irdp_data.ingest.decode import FrameDecoder
from irdp_data.ingest.digest import hashing, source_size
from irdp_data.ingest.feed import Feeder, Handler
from irdp_data.ingest.report import IngestReport, announce_repairs, check_streams, sync_report, wrench_report
from irdp_data.ingest.rows import RowWriter
from irdp_data.ingest.streams import StreamChoice, select_streams
from irdp_data.ingest.tf_chain import TfChain, recording_correction
from irdp_data.ingest_config import DATA_FIELDS, IngestConfig, matching_flags, with_dataset_settings
from irdp_data.sync import GridSync, StampRefusal

if TYPE_CHECKING:  # the store (zarr) and tqdm are imported when a file is ingested, not by `--help`
    from tqdm import tqdm

    from irdp_data.readers.base import ConnReader, Recording
    from irdp_data.store import DatasetWriter, EpisodeWriter

__all__ = ["check_dataset_config", "ingest_file", "source_changed"]

logger = logging.getLogger(__name__)


def ingest_file(
    path: str | Path,
    writer: DatasetWriter,
    cfg: IngestConfig,
    *,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    progress_position: int = 0,
    image_size_wh: tuple[int, int] | None = None,
    window_ns: tuple[int, int] | None = None,
) -> IngestReport:
    """Ingest one recording as one new episode of `writer` (a DatasetWriter held open).

    Returns an IngestReport ("ingested" or "skipped" when the same sha256 is already stored);
    raises an IrdpError for bad input, after the store has rolled the episode back. Frames are
    stored at cfg.image_size, `image_size_wh` (a stage's target) or the dataset's size if any;
    `window_ns` (log times, inclusive) ingests only that stretch of the recording (a segment)."""
    t_start = time.perf_counter()
    cfg = with_dataset_settings(cfg, writer.attrs.get("ingest_config"))  # the dataset's, where not told
    path = Path(path)
    file = str(path)
    notes = _Notes(file, log)
    if not path.exists():
        raise MissingStreamError("no such file or directory", file=file)
    size = source_size(path)
    digest = hashing(path)
    skipped = _already_stored(writer, file, size, digest) if window_ns is None else None
    if skipped is not None:
        skipped.seconds = time.perf_counter() - t_start
        return skipped
    check_dataset_config(writer, cfg)
    with _open(path, cfg.salvage) as rec:
        for line in rec.warnings:  # the reader's own lines name the file already
            notes.reader_warning(line)
        choice = select_streams(rec, cfg)
        for note in choice.notes:
            notes.note(note)
        streams = _FileStreams.wire(
            rec, file, choice, cfg, cfg.image_size or image_size_wh or writer.image_size("camera0_rgb")
        )
        provenance = _provenance(path, size, rec, choice, cfg, streams.rows.wrench_frame)
        bar = _progress_bar(rec, path, progress, progress_position)
        span_ns = window_ns[1] - window_ns[0] if window_ns is not None else rec.end_ns - rec.start_ns
        try:  # the episode's rows estimated from its span: a disk too small refuses it at its first rows
            with writer.episode(provenance, expected_rows=int(max(span_ns, 0) * 1e-9 * cfg.rate_hz) + 1) as ep:
                report = _fill_episode(rec, streams, writer, ep, cfg, notes, bar, digest.result, window_ns)
        finally:
            bar.close()
            streams.close()
    return _ingested(file, writer, cfg, choice, streams.sync.rows_emitted, report, notes.lines, t_start)


def _fill_episode(
    rec: Recording,
    streams: _FileStreams,
    writer: DatasetWriter,
    ep: EpisodeWriter,
    cfg: IngestConfig,
    notes: _Notes,
    bar: tqdm | _NoBar,
    digest: Callable[[], tuple[str, int]],
    window_ns: tuple[int, int] | None,
) -> dict[str, Any]:
    """The recording's rows into the open episode, its checks and its provenance; the sync report."""
    n_warned = len(rec.warnings)
    streams.feed(rec, ep, bar, window_ns)
    for line in rec.warnings[n_warned:]:  # losses found while reading (salvage only)
        notes.reader_warning(line)
    report = streams.check_and_report(cfg, notes)
    for line in streams.mount_notes:
        notes.warn(line)
    ep.provenance["wrench"] = {"frame_id": streams.wrench_frame_id, **wrench_report(streams.rows, cfg, notes.warn)}
    streams.extras(writer, ep, cfg, notes, rec)
    sha256 = digest()[0]
    _warn_if_source_changed(writer, ep.provenance["source"], sha256, notes)
    ep.provenance.update(
        sha256=sha256,
        sync_report=report,
        rates_hz={k: s["rate_hz"] for k, s in report["streams"].items()},
        warnings=list(notes.lines),
    )
    return report


def check_dataset_config(writer: DatasetWriter, cfg: IngestConfig) -> None:
    """Every episode of a dataset shares the settings that change what is stored."""
    stored = writer.attrs.get("ingest_config")
    resolved = config_to_dict(with_dataset_settings(cfg, stored))
    if stored is None:
        writer.set_root_attrs(ingest_config=resolved, stiffness_params=resolved["stiffness"])
        return
    # a key the dataset lacks predates it: it had the default (the scaled decoding: off)
    defaults = {**config_to_dict(with_dataset_settings(IngestConfig(), None)), "jpeg_scaled_decode": False}
    for key in DATA_FIELDS:
        was = stored.get(key, defaults[key])
        if was != resolved[key]:
            raise DatasetError(
                f"{writer.target}: dataset was ingested with {key}={was}, got {key}={resolved[key]};"
                f" {matching_flags(key, was, resolved[key])} would match"
            )


class _Notes:
    """One ingest's warnings: kept for the episode's provenance and said to the user as they come,
    through the module's logger or the caller's `say`."""

    def __init__(self, file: str, say: Callable[[str], None] | None) -> None:
        self.file = file
        self._say = say
        self.lines: list[str] = []

    def note(self, text: str) -> None:
        self._tell(logging.INFO, f"{self.file}: {text}")

    def warn(self, text: str) -> None:
        self.lines.append(text)
        self._tell(logging.WARNING, f"warning: {self.file}: {text}")

    def reader_warning(self, line: str) -> None:
        self.lines.append(line)
        self._tell(logging.WARNING, f"warning: {line}")

    def _tell(self, level: int, text: str) -> None:
        if self._say is None:
            logger.log(level, text)
        else:
            self._say(text)


@dataclass
class _FileStreams:
    """One recording's chosen streams, wired from its readers through the grid to the episode."""

    file: str  # the input as the user named it (rec.path may be a bag directory's inner file)
    choice: StreamChoice
    sync: GridSync
    feeder: Feeder
    readers: list[ConnReader]
    handlers: dict[Any, Handler]
    rows: RowWriter
    size_wh: tuple[int, int] | None  # the stored frame size (None: as recorded)
    wrench_frame_id: str = ""  # as the wrench messages name it
    mount_notes: tuple[str, ...] = ()  # what is unknown about the sensor -> TCP transform

    @classmethod
    def wire(
        cls, rec: Recording, file: str, choice: StreamChoice, cfg: IngestConfig, size_wh: tuple[int, int] | None
    ) -> _FileStreams:
        camera = "camera" in choice.topics
        wrench_frame = cfg.wrench_frame
        if wrench_frame is None:
            from irdp_data.messages import wrench_frame_is_base

            wrench_frame = "world" if wrench_frame_is_base(choice.msgtypes["wrench"]) else "tcp"
        if cfg.keep_raw_wrench:
            from irdp_data.raw_wrench import RawWrenchTap as Grid  # the grid, keeping the raw wrench too
        else:
            Grid = GridSync
        sync = Grid(cfg.rate_hz, camera=camera, wrench_mean_ns=round(cfg.wrench_mean_s * 1e9))
        feeder = Feeder(choice, cfg, file, sync, TfChain.for_recording(rec, choice, cfg))
        readers = rec.readers(list(feeder.kinds))
        handlers = feeder.bind(readers)
        topic = choice.topics.get("camera", "")
        damaged = rec.note_loss if cfg.salvage else None  # salvage: damaged frames replaced, noted
        decoder = (
            FrameDecoder(cfg.decode_threads, size_wh, file, topic, cfg.jpeg_scaled_decode, damaged) if camera else None
        )
        correction, frames, mount_notes = recording_correction(rec, choice, cfg, wrench_frame)
        rows = RowWriter(sync, decoder, cfg, wrench_frame, correction)
        return cls(file, choice, sync, feeder, readers, handlers, rows, size_wh, frames.wrench, tuple(mount_notes))

    def feed(
        self, rec: Recording, ep: EpisodeWriter, bar: tqdm | _NoBar, window_ns: tuple[int, int] | None = None
    ) -> None:
        """Every message of the chosen connections through the grid into `ep`; a stamp sequence
        the cleaners cannot repair is a TimestampError naming the topic it was on. With
        `window_ns`, the streams' messages logged outside it are left out (static TF is kept)."""
        topic_of = {r.key: r.topic for r in self.readers}
        handlers, feeder = self.handlers, self.feeder
        streams = {r.key for r in self.readers if r.topic in self.choice.topics.values()}
        start_ns = rec.start_ns  # a property that costs rosbags a scan of its index
        try:
            for batch in rec.raw_batches_by_conn(self.readers):  # an MCAP chunk, or 2048 messages
                if window_ns is not None:  # a segment: before the bulk path, which bypasses the handlers
                    batch = _in_window(batch, streams, window_ns)
                    if not batch:
                        continue
                feeder.take_batch(batch, handlers)  # on a stamp error, failed_key names the connection
                self.rows.drain(ep)
                bar.update(round((batch[-1][1] - start_ns) * 1e-9, 1) - bar.n)
            feeder.failed_key = None
            feeder.finish()
            self.rows.drain(ep, final=True)
        except StampRefusal as err:
            topic = topic_of.get(feeder.failed_key) or self.choice.topics.get(err.kind or "")
            raise TimestampError(err.reason, file=self.file, topic=topic, t_ns=err.t_ns) from None

    def check_and_report(self, cfg: IngestConfig, notes: _Notes) -> dict[str, Any]:
        """Refuse streams too short to ingest; the sync report, with its repairs announced."""
        cleaners = self.feeder.cleaners
        check_streams(notes.file, self.choice, cleaners, self.sync)
        report = sync_report(cfg, self.choice, cleaners, self.sync)
        for kind, st in report["streams"].items():
            announce_repairs(notes.warn, self.choice.topics[kind], st)
        return report

    def extras(
        self, writer: DatasetWriter, ep: EpisodeWriter, cfg: IngestConfig, notes: _Notes, rec: Recording
    ) -> None:
        """Before the commit: a salvaged recording's losses; the camera's frame size and whether
        frames were resized (to the dataset's size); the raw-rate wrench if asked."""
        if rec.losses:
            ep.provenance.update(salvaged=True, lost=list(rec.losses))
        decoder = self.rows.decoder
        if decoder is not None and decoder.first_wh is not None:  # the camera's own size (aspect check)
            ep.provenance["camera_wh"] = list(decoder.first_wh)
        _note_resize(self, self.size_wh, cfg, notes)
        if cfg.keep_raw_wrench:
            from irdp_data.raw_wrench import keep_raw_from_sync

            keep_raw_from_sync(writer, ep, self.sync, cfg.wrench_sign, self.rows.wrench_frame, self.file)

    def close(self) -> None:
        if self.rows.decoder is not None:
            self.rows.decoder.close()


def _in_window(batch: list[Any], streams: set[Any], window_ns: tuple[int, int]) -> list[Any]:
    """The batch without the streams' messages logged outside `window_ns` (a segment)."""
    lo, hi = window_ns
    return [rec for rec in batch if rec[0] not in streams or lo <= rec[1] <= hi]


def _note_resize(streams: _FileStreams, size_wh: tuple[int, int] | None, cfg: IngestConfig, notes: _Notes) -> None:
    """Say once when a recording's frames were resized to the size the dataset already stores."""
    decoder = streams.rows.decoder
    first = decoder.first_wh if decoder is not None else None
    if cfg.image_size is None and size_wh is not None and first is not None and first != tuple(size_wh):
        notes.warn(f"camera frames are {first[0]}x{first[1]}, resized to the dataset's {size_wh[0]}x{size_wh[1]}")


def _already_stored(
    writer: DatasetWriter, file: str, size: int, digest: Future[tuple[str, int]]
) -> IngestReport | None:
    """A "skipped" report when the source is stored already; only one of the same size can be,
    so the digest is waited for only then."""
    episodes = writer.attrs["episodes"]
    if not any(ep.get("size_bytes", size) == size for ep in episodes):
        return None
    sha256 = digest.result()[0]
    for index, ep in enumerate(episodes):
        if ep.get("sha256") == sha256:
            msg = f"skipped {file}: already in {writer.target} as episode {index} (sha256 {sha256[:12]})"
            return IngestReport(file, "skipped", msg, episode=index)
    return None


def _warn_if_source_changed(writer: DatasetWriter, source: str, sha256: str, notes: _Notes) -> None:
    """A path ingested before with other content was edited in place: say so (it becomes a new episode)."""
    text = source_changed(writer.attrs["episodes"], source, sha256)
    if text is not None:
        notes.warn(text)


def source_changed(episodes: list[dict[str, Any]], source: str, sha256: str) -> str | None:
    """The warning for a source path stored before with another sha256, else None."""
    for index, ep in enumerate(episodes):
        if ep.get("source") == source and ep.get("sha256") not in (None, sha256):
            return (
                f"the source changed since episode {index} was ingested from it (sha256 {ep['sha256'][:12]} then, "
                f"{sha256[:12]} now): stored as a new episode"
            )
    return None


def _open(path: Path, salvage: bool) -> Recording:
    from irdp_data.readers import RecordingWarning, open_recording

    with warnings_module.catch_warnings():
        warnings_module.simplefilter("ignore", RecordingWarning)  # announced by the caller, once
        return open_recording(path, salvage=salvage)


def _provenance(
    path: Path, size: int, rec: Recording, choice: StreamChoice, cfg: IngestConfig, wrench_frame: str
) -> dict[str, Any]:
    from irdp_data.labels import episode_labels

    return {
        "source": str(path.resolve()),
        "sha256": None,  # filled in before the commit
        "size_bytes": size,
        "format": rec.format,
        "topics": dict(choice.topics),
        "msgtypes": dict(choice.msgtypes),
        "pose_child_frame": cfg.pose_child_frame,
        "wrench_frame_in_source": wrench_frame,
        "ingest_config": config_to_dict(cfg),
        "ingested_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        **episode_labels(rec.metadata, cfg.task, cfg.success, cfg.tags),  # task, success, tags
        "metadata": {name: dict(record) for name, record in rec.metadata.items()},  # what the recording says of itself
    }


class _NoBar:
    """What the ingest asks of a progress bar, when none is shown."""

    n = 0.0

    def update(self, n: float) -> None:
        pass

    def close(self) -> None:
        pass


def _progress_bar(rec: Recording, path: Path, progress: bool, position: int) -> tqdm | _NoBar:
    """Seconds of the recording fed so far."""
    if not progress:
        return _NoBar()
    from tqdm import tqdm

    duration_s = max((rec.end_ns - rec.start_ns) * 1e-9, 0.0)
    return tqdm(
        total=round(duration_s, 1),
        unit="s",
        desc=path.name[:30],
        leave=False,
        position=position,
        bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s",
    )


def _ingested(
    file: str,
    writer: DatasetWriter,
    cfg: IngestConfig,
    choice: StreamChoice,
    n_steps: int,
    report: dict[str, Any],
    warnings: list[str],
    t_start: float,
) -> IngestReport:
    episode = int(writer.attrs["n_episodes"]) - 1
    rates = ", ".join(f"{k} {choice.topics[k]} ({report['streams'][k]['rate_hz']:.0f} Hz)" for k in choice.topics)
    msg = f"ingested {file}: episode {episode}, {n_steps} steps ({n_steps / cfg.rate_hz:.1f} s at {cfg.rate_hz:g} Hz); {rates}"
    prov = writer.attrs["episodes"][episode]
    return IngestReport(file, "ingested", msg, n_steps, episode, time.perf_counter() - t_start, warnings, prov)
