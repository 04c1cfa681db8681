"""Fixtures shared by the whole test suite (keep this small)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
# Recordings made by other people, kept outside the repository (read-only, never committed).
REAL_RECORDINGS = (REPO_ROOT / ".." / "shared" / "real-recordings").resolve()


@pytest.fixture(scope="session")
def real_recordings() -> Path:
    """The shared real-recordings folder; skips the test where it is absent."""
    if not REAL_RECORDINGS.is_dir():
        pytest.skip(f"no real recordings at {REAL_RECORDINGS}")
    return REAL_RECORDINGS


# (fmt, ros2_storage, file name) for every output RecordingWriter supports.
RECORDING_KINDS = [
    ("mcap", "mcap", "rec.mcap"),
    ("ros2", "mcap", "rec_ros2_mcap"),
    ("ros2", "sqlite3", "rec_ros2_sqlite3"),
    ("ros1", "mcap", "rec.bag"),
]


@pytest.fixture(params=RECORDING_KINDS, ids=[k[2] for k in RECORDING_KINDS])
def recording_kind(request: pytest.FixtureRequest) -> tuple[str, str, str]:
    """Parametrizes a test over every recording format: (fmt, ros2_storage, file name)."""
    return request.param
