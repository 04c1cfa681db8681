"""Crash at every file-operation boundary of an append and its commit.

A forked child appends an episode and dies (os._exit, like kill -9) just before its k-th file
operation (rename/replace, link, unlink, rmdir, mkdir, rmtree, opening a file to write), for
every k until the append completes. After each crash: the dataset opens, readers see either
the old episodes or the old ones plus the whole new one (never part of one), recovery by the
next writer never undoes an episode readers saw as committed, and the next append completes.
Disk full (a small tmpfs, or RLIMIT_FSIZE where mounting is not allowed) is tested here too.
"""

from __future__ import annotations

import builtins
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from dataset_snapshot import snapshot

from irdp_data.errors import StorageError
from irdp_data.store import CONTRACT, DatasetWriter, open_dataset

_CRASH = 77  # the child's exit status when it crashed on purpose


def _rows(n: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "timestamp": 1.7e9 + np.arange(n) * 0.1 + seed,
        "tcp_pos": rng.normal(size=(n, 3)).astype(np.float32),
        "wrench_world": rng.normal(size=(n, 6)).astype(np.float32),
        "camera0_rgb": rng.integers(0, 255, size=(n, 4, 5, 3), dtype=np.uint8),
    }


def _append(path: Path, rows: dict[str, np.ndarray], source: str) -> None:
    with DatasetWriter(path, root_attrs={"ingest_config": {"rate_hz": 10.0}}) as ds:
        with ds.episode({"source": source, "sha256": source * 4}, flush_rows=4) as ep:
            for i in range(0, len(rows["timestamp"]), 3):  # several appends and flushes
                ep.append({k: v[i : i + 3] for k, v in rows.items()})


def _install_crash_at(k: int) -> None:
    """Make the k-th file operation of this process (counted from now) exit it instead."""
    count = [0]

    def wrap(fn):
        def op(*args, **kwargs):
            count[0] += 1
            if count[0] == k:
                os._exit(_CRASH)
            return fn(*args, **kwargs)

        return op

    for name in ("replace", "rename", "link", "unlink", "remove", "rmdir", "mkdir"):
        setattr(os, name, wrap(getattr(os, name)))
    shutil.rmtree = wrap(shutil.rmtree)
    real_open = builtins.open
    wrapped_open = wrap(real_open)
    builtins.open = lambda file, mode="r", *a, **kw: (wrapped_open if any(c in mode for c in "wax+") else real_open)(
        file, mode, *a, **kw
    )
    import io

    io.open = builtins.open


def _crash_child(k: int, path: Path, rows: dict[str, np.ndarray], source: str) -> int:
    """Run the append in a forked child that crashes before its k-th file operation; exit status."""
    pid = os.fork()
    if pid == 0:  # child
        try:
            _install_crash_at(k)
            _append(path, rows, source)
        except BaseException:  # noqa: BLE001
            os._exit(1)
        os._exit(0)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


def _episodes(path: Path) -> list[dict[str, np.ndarray]]:
    if not path.exists():
        return []
    ds = open_dataset(path)
    return [ds.episode(i) for i in range(ds.n_episodes)]


def _same(a: dict[str, np.ndarray], rows: dict[str, np.ndarray]) -> bool:
    return all(np.array_equal(a[k], v.astype(CONTRACT[k][1])) for k, v in rows.items())


def _sweep(
    tmp_path: Path, committed: list[dict[str, np.ndarray]], keys: tuple[str, ...] | None = None, stride: int = 1
) -> int:
    """Crash at every `stride`-th file operation of one append; returns how many there were (to within
    the stride)."""
    new, after = _rows(5, 5), _rows(2, 9)
    if keys is not None:
        new, after = ({k: v[k] for k in keys} for v in (new, after))
    start = tmp_path / "start"
    start.mkdir()
    for i, rows in enumerate(committed):
        _append(start / "d.zarr", rows, f"old{i}")
    for k in range(1, 1000, stride):
        path = tmp_path / f"k{k}" / "d.zarr"
        shutil.copytree(start, path.parent)
        code = _crash_child(k, path, new, "new")
        if code == 0:
            return k - 1
        assert code == _CRASH, f"crash point {k}: the child failed on its own (exit {code})"
        seen = _episodes(path)  # what a reader sees right after the crash
        assert len(seen) in (len(committed), len(committed) + 1), k
        assert all(_same(e, r) for e, r in zip(seen, committed)), k
        if len(seen) > len(committed):
            assert _same(seen[-1], new), f"crash point {k}: a partial episode is visible"
        with DatasetWriter(path):  # recovery
            pass
        recovered = _episodes(path)
        assert len(recovered) == len(seen), f"crash point {k}: recovery changed the committed episodes"
        assert all(_same(e, r) for e, r in zip(recovered, seen[: len(committed)])), k
        _append(path, after, "after")  # the next ingest completes
        final = _episodes(path)
        assert len(final) == len(seen) + 1 and _same(final[-1], after), k
        leftovers = [p.name for p in path.parent.iterdir() if p.name not in ("d.zarr", ".d.zarr.lock")]
        assert not leftovers, (k, leftovers)
        assert not list(path.rglob("*.partial")) and not (path / ".irdp_journal.json").exists(), k
        if "camera0_rgb" in new:  # one frame file a row: none past the rows written (or rolled back)
            assert len(list((path / "data" / "camera0_rgb").glob("c.*"))) == sum(
                len(e["camera0_rgb"]) for e in final
            ), k
        shutil.rmtree(path.parent)
    raise AssertionError("the append never completed")


def test_crash_at_every_5th_file_operation_of_an_append_and_commit(tmp_path):
    """The default run's sample of the sweep below (every operation: ~20 s here)."""
    assert _sweep(tmp_path, [_rows(7, 1)], stride=5) > 20


@pytest.mark.slow
def test_crash_at_every_file_operation_of_an_append_and_commit(tmp_path):
    n_ops = _sweep(tmp_path, [_rows(7, 1)])
    print(f"{n_ops} file operations in an append")
    assert n_ops > 20  # the sweep really walked through the append (journal, chunks, metadata, commit)


@pytest.mark.slow  # ~20 s: the creation of a dataset has more file operations than an append
def test_crash_at_every_file_operation_of_a_first_episode(tmp_path):
    assert _sweep(tmp_path, [], keys=("timestamp", "camera0_rgb")) > 20  # two arrays: the sweep stays short


def test_a_crash_after_the_commit_point_keeps_the_episode(tmp_path):
    """A crash between the commit point and the journal's removal: attributes written, journal not yet removed."""
    path = tmp_path / "d.zarr"
    _append(path, _rows(7, 1), "a")
    journal = {}
    with DatasetWriter(path) as ds:  # an episode fully written; keep a copy of its journal
        with ds.episode({"source": "b", "sha256": "b" * 4}) as ep:
            ep.append(_rows(5, 2))
            journal = json.loads((path / ".irdp_journal.json").read_text())
    (path / ".irdp_journal.json").write_text(json.dumps(journal))  # as if killed before the unlink
    assert open_dataset(path).n_episodes == 2
    with DatasetWriter(path):
        pass
    assert open_dataset(path).n_episodes == 2 and not (path / ".irdp_journal.json").exists()


# -- disk full ---------------------------------------------------------------------------------


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs (4096 inodes) when this process may mount one; else None."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if shutil.which("mount") and os.geteuid() == 0:
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=2m,nr_inodes=4096", "tmpfs", str(mnt)], capture_output=True
        )
        if done.returncode == 0:
            yield mnt
            subprocess.run(["umount", str(mnt)], check=False)
            return
    yield None


_FILL = """
import sys, numpy as np
sys.path.insert(0, {tests!r})
from test_store_crash_points import _append, _rows
from irdp_data.cli_runner import guarded
def body():
    _append(__import__('pathlib').Path({path!r}), {{**_rows(4, 3), "camera0_rgb": np.random.default_rng(0).integers(0, 255, (4, 240, 320, 3), np.uint8)}}, "big")
sys.exit(guarded(body))
"""


def test_disk_full_during_an_ingest_is_one_line_and_the_dataset_unchanged(tmp_path, small_disk):
    root = small_disk if small_disk is not None else tmp_path
    print("disk full by", "a 2 MiB tmpfs" if small_disk is not None else "RLIMIT_FSIZE (EFBIG)")
    path = root / "d.zarr"
    _append(path, _rows(7, 1), "a")
    before = snapshot(path)
    if small_disk is not None:  # leave ~150 KiB free: the episode's frames (~900 KiB) do not fit
        st = os.statvfs(root)
        (root / "filler").write_bytes(b"\0" * (st.f_bavail * st.f_frsize - 150_000))
        limit = None
    else:  # no mount allowed: a file-size limit makes the big chunk's write fail with EFBIG
        limit = 100_000
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path.cwd()), os.environ.get("PYTHONPATH", "")])}

    def preexec() -> None:
        if limit is not None:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    code = _FILL.format(tests=str(Path(__file__).parent), path=str(path))
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, preexec_fn=preexec, timeout=120
    )
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in done.stderr, done.stderr
    assert str(path) in lines[0]
    if small_disk is not None:
        (root / "filler").unlink()
    assert snapshot(path) == before
    with DatasetWriter(path):  # what was left is repaired
        pass
    assert not list(path.rglob("*.partial")) and not (path / ".irdp_journal.json").exists()
    _append(path, _rows(3, 4), "next")
    assert open_dataset(path).n_episodes == 2


def test_disk_full_during_the_rollback_is_one_line(tmp_path, small_disk):
    """The file system runs out of inodes mid-episode (a tmpfs with nr_inodes), so the rollback's
    own metadata writes (temp file + rename) fail too:
    one StorageError line; readers see only committed episodes, temp files are gone, and once
    there is room the next writer finishes the rollback from the journal."""
    if small_disk is None:
        pytest.skip("needs a small tmpfs (mount not permitted here)")
    path = small_disk / "d.zarr"
    _append(path, _rows(7, 1), "a")
    before = snapshot(path)
    fillers = small_disk / "fillers"
    fillers.mkdir()
    with pytest.raises(StorageError) as err:
        with DatasetWriter(path) as ds:
            with ds.episode({"source": "b", "sha256": "b" * 4}, flush_rows=2) as ep:
                ep.append(_rows(2, 2))
                ep.flush()
                # no inode left: no new file (a chunk, nor the rollback's temp files) can be made
                try:
                    for i in range(100_000):
                        (fillers / str(i)).touch()
                except OSError:
                    pass
                ep.append(_rows(2, 3))  # new frame chunks: no inode for them
                ep.flush()
    line = str(err.value)
    # refused before the disk filled (the free-space check), or by the file system
    assert "\n" not in line and str(path) in line, line
    assert "No space left on device" in line or "not enough free space" in line, line
    assert not list(path.rglob("*.partial"))
    assert snapshot(path) == before  # readers are fine
    rolled_back = not (path / ".irdp_journal.json").exists()
    print("rollback", "completed" if rolled_back else "left to the next writer", "on the full disk")
    shutil.rmtree(fillers)
    with DatasetWriter(path):
        pass
    assert not (path / ".irdp_journal.json").exists()
    assert all(open_dataset(path).arrays[k].shape[0] == 7 for k in ("tcp_pos", "camera0_rgb"))
    _append(path, _rows(3, 4), "next")
    assert open_dataset(path).n_episodes == 2
