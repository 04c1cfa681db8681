"""Errors a user can hit. Each one renders as a single line naming the file, topic and time.

The CLI catches `IrdpError`, prints `str(err)` without a traceback and exits non-zero.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "IrdpError",
    "InputError",
    "UnsupportedFormatError",
    "MissingStreamError",
    "AmbiguousStreamError",
    "DecodeError",
    "CorruptRecordingError",
    "PartialRecordingError",
    "BadValueError",
    "TimestampError",
    "DatasetError",
    "StorageError",
    "ConfigError",
    "CheckpointError",
]


class IrdpError(Exception):
    """Root of every error the toolkit reports to a user."""


class InputError(IrdpError):
    """A problem with one input recording, located by file, topic and time."""

    def __init__(
        self,
        message: str,
        *,
        file: str | Path | None = None,
        topic: str | None = None,
        t_ns: int | None = None,
    ) -> None:
        self.file = None if file is None else str(file)
        self.topic = topic
        self.t_ns = t_ns
        self.reason = message
        super().__init__(self._render())

    def _render(self) -> str:
        where = []
        if self.file is not None:
            where.append(self.file)
        if self.topic is not None:
            where.append(f"topic {self.topic}")
        if self.t_ns is not None:
            where.append(f"t={self.t_ns / 1e9:.6f}s")
        prefix = ": ".join([", ".join(where)]) if where else ""
        line = f"{prefix}: {self.reason}" if prefix else self.reason
        return " ".join(line.split())  # always one line


class UnsupportedFormatError(InputError):
    """Not a recording we can read (not MCAP/bag, or a non-ROS encoding such as JSON)."""


class MissingStreamError(InputError):
    """A required stream (camera, wrench, pose) is absent or too short."""


class AmbiguousStreamError(InputError):
    """Several topics could be the stream; the user must choose with a flag."""


class DecodeError(InputError):
    """A message (image, CDR payload) could not be decoded."""


class CorruptRecordingError(InputError):
    """The reader library failed on the file's bytes (a damaged chunk, index or database)."""


class PartialRecordingError(InputError):
    """A recording with less data than it promises (truncated, a hole, fewer messages than its
    index lists): refused unless --salvage."""


class BadValueError(InputError):
    """NaN, infinite, float32-overflowing or physically absurd values in a stream."""


class TimestampError(InputError):
    """Header stamps that go backwards, repeat beyond repair, or jump."""


class DatasetError(IrdpError):
    """A dataset on disk is missing, locked, or does not follow the contract."""


class StorageError(DatasetError):
    """The file system refused a write (disk full, a file where a folder should be, ...)."""


class ConfigError(IrdpError):
    """A configuration value is invalid: says what was expected and what was given."""


class CheckpointError(DatasetError):
    """A checkpoint folder that is incomplete, corrupt, or whose config does not match its weights."""
