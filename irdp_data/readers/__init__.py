"""Open any supported recording: `open_recording(path) -> Recording`.

- a bare `.mcap` (ROS 2 CDR): rosbags when the file is intact (fastest), else the `mcap`
  library (non-ROS encodings are listed but refused; a truncated file is refused, or with
  salvage=True read up to its last complete record with a warning);
- a ROS 2 bag directory (sqlite3 or mcap storage) or a lone `.db3`: rosbags (a directory whose
  single .mcap file is truncated is treated like a bare one);
- a ROS 1 `.bag`: rosbags; one without a readable index (a recorder killed before writing it)
  is refused saying what its chunks hold, or with salvage=True read from them in file order
  (`ros1_scan`, as `rosbag reindex` does).

Only regular files are opened (`irdp_data.source_files`). The format is told by content (magic
bytes), not by name. No ROS install is needed: message
definitions come from the recording itself.

Damaged files: whatever a reader library raises (zstd, struct, OverflowError, MemoryError, OSError,
apsw, assertions) is an InputError subclass naming the file, at open and while reading; a stream
with fewer messages than the file's index lists is a PartialRecordingError. salvage=True keeps
what can be read instead and lists the losses in `Recording.losses`.
"""

from __future__ import annotations

from pathlib import Path

from irdp_data.errors import (
    CorruptRecordingError,
    InputError,
    IrdpError,
    PartialRecordingError,
    UnsupportedFormatError,
)
from irdp_data.readers._fastcdr import STANDARD_KIND
from irdp_data.readers.base import RawMessage, Recording, RecordingWarning, TopicInfo
from irdp_data.readers.mcap_reader import MCAP_MAGIC, McapRecording, mcap_metadata
from irdp_data.readers.rosbags_reader import RosbagsRecording
from irdp_data.source_files import check_source

__all__ = ["STANDARD_KIND", "open_recording", "Recording", "RawMessage", "TopicInfo", "RecordingWarning"]

_ROS1_MAGIC = b"#ROSBAG V2.0\n"
_SQLITE_MAGIC = b"SQLite format 3\x00"


def open_recording(path: str | Path, salvage: bool = False) -> Recording:
    """Open a recording for reading; raises UnsupportedFormatError / InputError with a one-line reason.

    salvage: read what can be read of a truncated or damaged file (see the module docstring).
    """
    path = Path(path)
    try:
        return _open(path, salvage)
    except IrdpError:
        raise
    except Exception as err:  # noqa: BLE001  (a reader library failing on damaged bytes, whatever it raises)
        raise CorruptRecordingError(
            f"damaged recording: cannot open it ({type(err).__name__}: {err})", file=path
        ) from None


def _unindexed_ros1(path: Path, salvage: bool, err: UnsupportedFormatError) -> Recording:
    """A ROS 1 bag rosbags cannot index (a recorder killed before writing the index): refused
    saying what its chunks hold, or with salvage read from them (`ros1_scan`)."""
    from irdp_data.readers.ros1_scan import Ros1ScanRecording, scan_ros1

    scan = scan_ros1(path)
    if not scan.messages:
        raise CorruptRecordingError(
            f"{err.reason}; its chunks hold no complete message either ({scan.stopped or 'none written'}), "
            "so --salvage cannot help: the recording is lost",
            file=path,
        ) from None
    what = (
        f"a ROS 1 bag without a readable index, as a recorder that did not finish leaves it ({err.reason}): "
        f"{scan.messages} messages readable in its chunks ({scan.stopped or 'read to the end of the file'})"
    )
    if not salvage:
        raise PartialRecordingError(
            f"{what}; --salvage reads the chunks in order without the index (as `rosbag reindex` does)", file=path
        )
    return Ros1ScanRecording(path, scan, f"{what}, read without the index; the rest is lost")


def _open(path: Path, salvage: bool) -> Recording:
    check_source(path)  # a FIFO or a device is never opened: reading one blocks or never ends
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            try:
                return RosbagsRecording(path, "ros2", salvage)
            except Exception:
                inner = sorted(path.glob("*.mcap"))
                if len(inner) != 1:
                    raise
                rec = McapRecording(inner[0], salvage)  # a recorder killed mid-file: read it like a bare MCAP
                rec.format = "ros2-mcap"
                return rec
        raise UnsupportedFormatError("a directory without metadata.yaml is not a ROS 2 bag", file=path)
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError as err:
        raise InputError(f"cannot read: {err.strerror}", file=path) from None
    if not head:
        raise UnsupportedFormatError("empty file", file=path)
    if head.startswith(MCAP_MAGIC):
        if path.suffix == ".mcap":
            try:
                rec = RosbagsRecording(path, "ros2", salvage)
            except Exception:  # noqa: BLE001  (truncated, non-ROS profile or encoding, damaged: the mcap library judges)
                pass
            else:
                rec.metadata = mcap_metadata(path)
                return rec
        return McapRecording(path, salvage)
    if head.startswith(_ROS1_MAGIC):
        try:
            return RosbagsRecording(path, "ros1", salvage)
        except UnsupportedFormatError as err:  # no index, or a damaged one: the chunks may still hold it
            return _unindexed_ros1(path, salvage, err)
    if head.startswith(b"#ROSBAG V"):
        raise UnsupportedFormatError(
            f"unsupported ROS bag version {head[9:12].decode(errors='replace')} (expected 2.0)", file=path
        )
    if head.startswith(_SQLITE_MAGIC) and path.suffix == ".db3":
        return RosbagsRecording(path, "ros2", salvage)
    raise UnsupportedFormatError(f"not an MCAP file, ROS 2 bag or ROS 1 bag (starts with {head[:8]!r})", file=path)
