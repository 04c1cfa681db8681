"""What killed or failed writers leave beside a dataset is removed by the next run, and only
what a process that is gone left: the build folders of a killed export (`.NAME.tmp-*`) or of a
killed filter/remove (`..NAME.edit-*.tmp-*`), lock files (never one for a dataset that was never
made). A disk too full for an append refuses it before writing, so nothing is left half-written
for the next command (recompute) to trip over."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from dataset_snapshot import snapshot
from recording_factory import write_recording

from irdp_data.cli import main
from irdp_data.errors import StorageError
from irdp_data.store import DatasetWriter, open_dataset


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three ingested recordings (1.5 s, 32x24 JPEG camera)."""
    tmp = tmp_path_factory.mktemp("leftovers")
    out = tmp / "base.zarr"
    for i in range(3):
        rec = tmp / f"r{i}.mcap"
        write_recording(rec, duration_s=1.5 + 0.1 * i, pose_hz=50.0, wrench_hz=200.0)
        assert main(["ingest", str(rec), "--out", str(out), "--no-progress", "--success", "true"]) == 0
    return out


def _beside(folder: Path, name: str) -> list[str]:
    """Names in `folder` that a writer of `name` made besides `name` itself."""
    return sorted(p.name for p in folder.iterdir() if p.name != name and name in p.name)


# A child that SIGKILLs itself at the first episode commit of a dataset it writes (the build
# folder of a filter/remove then still holds that episode's temporary dataset), or in the
# middle of an export.
_CHILD = """
import os, signal, sys
from irdp_data import store
from irdp_data.cli import main
def die(*args, **kwargs):
    os.kill(os.getpid(), signal.SIGKILL)
if sys.argv[1] == "export":
    from irdp_data.export import dp
    dp._create = die
else:
    store.DatasetWriter._commit = die
sys.exit(main(sys.argv[2:]))
"""


def _killed(*argv: str) -> None:
    done = subprocess.run([sys.executable, "-c", _CHILD, *argv], capture_output=True, text=True, timeout=120)
    assert done.returncode == -signal.SIGKILL, done.stderr


@pytest.mark.parametrize("op", ["filter", "remove"])
def test_a_killed_edit_leaves_nothing_the_next_run_keeps(base: Path, tmp_path: Path, op: str) -> None:
    ds = Path(shutil.copytree(base, tmp_path / "ds.zarr"))
    argv = (
        ["filter", str(ds), "--out", str(tmp_path / "out.zarr")]
        if op == "filter"
        else ["remove", str(ds), "--episodes", "1"]
    )
    target = "out.zarr" if op == "filter" else "ds.zarr"
    _killed("commit", *argv, *(["--yes"] if op == "remove" else []))
    assert _beside(tmp_path, target)  # the killed run's build folder, its temporary dataset, its lock
    assert main([*argv, *(["--yes"] if op == "remove" else [])]) == 0
    assert _beside(tmp_path, target) == []
    assert open_dataset(tmp_path / target).n_episodes == (3 if op == "filter" else 2)


def test_a_killed_export_is_cleaned_up_by_the_next_and_a_live_ones_folder_kept(base: Path, tmp_path: Path) -> None:
    out = tmp_path / "dp.zarr"
    _killed("export", "export", str(base), "--format", "dp", "--out", str(out))
    assert [n for n in _beside(tmp_path, "dp.zarr") if ".tmp-" in n]  # the killed export's stage
    live = tmp_path / f".dp.zarr.tmp-{os.getpid()}-0123abcd"  # a live process's (this one's)
    live.mkdir()
    assert main(["export", str(base), "--format", "dp", "--out", str(out)]) == 0
    assert _beside(tmp_path, "dp.zarr") == [live.name]
    assert (out / ".zgroup").is_file()


def test_lock_files_do_not_pile_up(base: Path, tmp_path: Path, capsys) -> None:
    never = tmp_path / "never.zarr"
    assert main(["ingest", str(tmp_path / "missing.mcap"), "--out", str(never), "--no-progress"]) == 2
    with pytest.raises(StorageError):
        with DatasetWriter(tmp_path / "failed.zarr") as w:
            with w.episode({"source": "x", "sha256": "x"}):
                raise StorageError("a failing episode")
    ds = Path(shutil.copytree(base, tmp_path / "ds.zarr"))
    with DatasetWriter(ds):
        assert (tmp_path / ".ds.zarr.lock").exists()  # held while writing
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds.zarr"]


def test_a_waiter_given_a_deleted_lock_file_takes_the_new_one(tmp_path: Path) -> None:
    """Two writers queued behind a third: each is given the lock in turn, never both at once."""
    code = (
        "import sys, time; from irdp_data.cli_runner import configure_logging; "
        "from irdp_data.store import DatasetWriter; configure_logging(); "  # the wait is said on stderr
        "w = DatasetWriter(sys.argv[1]); w.__enter__(); print('in', flush=True); time.sleep(0.3); "
        "print('out', flush=True); w.__exit__(None, None, None)"
    )
    path = tmp_path / "d.zarr"
    with DatasetWriter(path):
        cmd = [sys.executable, "-c", code, str(path)]
        procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
        for p in procs:  # both are waiting for this writer
            assert p.stderr.readline().startswith("waiting")
    lines = [p.communicate(timeout=60)[0].split() for p in procs]
    assert all(line[-2:] == ["in", "out"] for line in lines)
    assert not (tmp_path / ".d.zarr.lock").exists()


@pytest.fixture
def small_disk(tmp_path: Path):
    """A 4 MiB tmpfs when this process may mount one."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if not shutil.which("mount") or os.geteuid() != 0:
        pytest.skip("needs a small tmpfs (mount not permitted here)")
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("needs a small tmpfs (mount failed)")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=False)


def test_a_disk_too_full_for_an_append_refuses_it_and_recompute_then_works(
    base: Path, small_disk: Path, capsys
) -> None:
    ds = Path(shutil.copytree(base, small_disk / "ds.zarr"))
    before = snapshot(ds)
    st = os.statvfs(small_disk)
    # 2 MB left: room for a slab of the recording's rows, not for all 900 of them (a 4 KiB block
    # of the tmpfs each frame), so the estimate refuses it before any is written
    (small_disk / "filler").write_bytes(b"\0" * (st.f_bavail * st.f_frsize - 2_000_000))
    rec = small_disk.parent / "long.mcap"
    write_recording(rec, duration_s=90.0, camera_hz=10.0, pose_hz=20.0, wrench_hz=20.0)
    capsys.readouterr()
    assert main(["ingest", str(rec), "--out", str(ds), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("error:") == 1 and "Traceback" not in err, err
    assert "not enough free space" in err and str(ds) in err, err
    assert snapshot(ds) == before and not (ds / ".irdp_journal.json").exists()
    assert main(["recompute", str(ds), "--f-max", "8"]) == 0  # on the same full disk: the copy fits
    said = capsys.readouterr()
    assert "half-written" not in said.out + said.err
    assert open_dataset(ds).attrs["stiffness_params"]["f_max_n"] == 8.0
    assert np.array_equal(open_dataset(ds).episode_ends, open_dataset(base).episode_ends)
