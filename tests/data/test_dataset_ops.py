"""irdp-data filter / merge / remove / recompute on real ingested datasets, and crashes (SIGKILL)
in the middle of remove, merge and recompute: the path holds the old or the new dataset."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from recording_factory import write_recording

from irdp_data.cli import main
from irdp_data.compliance import StiffnessParams, adaptive_stiffness, virtual_target
from irdp_data.dataset_ops import recover_edit
from irdp_data.errors import ConfigError, DatasetError
from irdp_data.store import open_dataset

LABELS = [("wipe", "true"), ("wipe", "false"), ("flip", "true"), ("wipe", "true")]


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four ingested recordings (1.5 .. 2.4 s, 32x24 JPEG camera), labelled wipe/flip."""
    tmp = tmp_path_factory.mktemp("ops")
    out = tmp / "base.zarr"
    for i, (task, ok) in enumerate(LABELS):
        rec = tmp / f"r{i}.mcap"
        write_recording(rec, duration_s=1.5 + 0.3 * i, pose_hz=50.0, wrench_hz=200.0)
        assert main(["ingest", str(rec), "--out", str(out), "--no-progress", "--task", task, "--success", ok]) == 0
    return out


def _copy(base: Path, tmp: Path, name: str = "ds.zarr") -> Path:
    shutil.copytree(base, tmp / name)
    return tmp / name


def content(path: Path) -> dict:
    """What a reader sees, less the edit history (tokens and times differ between runs)."""
    ds = open_dataset(path)
    attrs = {k: v for k, v in ds.attrs.items() if k != "history"}
    attrs["episodes"] = [{k: v for k, v in e.items() if k != "stiffness_recomputed_utc"} for e in attrs["episodes"]]
    out = {"attrs": json.dumps(attrs, sort_keys=True), "ends": ds.episode_ends.tolist()}
    for k in ds.keys:
        out[k] = np.asarray(ds.arrays[k][: ds.n_steps]).tobytes()
    return out


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".edit" in p.name)


def test_filter_merge_remove_recompute(base: Path, tmp_path: Path, capsys) -> None:
    src = open_dataset(base)
    sources = [e["source"] for e in src.attrs["episodes"]]
    # filter: wipe successes -> episodes 0 and 3, rows identical to the source's
    out = tmp_path / "f.zarr"
    assert main(["filter", str(base), "--out", str(out), "--task", "wipe", "--success-only"]) == 0
    assert "2 of 4 episodes" in capsys.readouterr().out
    f = open_dataset(out)
    assert [e["source"] for e in f.attrs["episodes"]] == [sources[0], sources[3]]
    for new, old in ((0, 0), (1, 3)):
        for k in src.keys:
            np.testing.assert_array_equal(f.episode(new, [k])[k], src.episode(old, [k])[k])
    assert f.attrs["history"][-1]["op"] == "filter" and f.attrs["ingest_config"] == src.attrs["ingest_config"]
    assert main(["filter", str(base), "--out", str(out), "--episodes", "1"]) == 2  # never overwrites
    # merge: base + filtered: the filtered episodes are duplicates and are skipped
    m = tmp_path / "m.zarr"
    assert main(["merge", str(base), str(out), "--out", str(m)]) == 0
    text = capsys.readouterr().out
    assert "merged 4 episodes" in text and "2 duplicates skipped" in text
    assert content(m) | {"attrs": ""} == content(base) | {"attrs": ""}
    # remove in place: episode 1 goes, the others renumber
    assert main(["remove", str(m), "--episodes", "1", "--yes"]) == 0
    assert "renumbered: 2->1, 3->2" in capsys.readouterr().out
    assert [e["source"] for e in open_dataset(m).attrs["episodes"]] == [sources[0], sources[2], sources[3]]
    assert main(["remove", str(m), "--episodes", "0-2", "--yes"]) == 2  # never every episode
    assert "would leave none" in capsys.readouterr().err
    assert open_dataset(m).n_episodes == 3
    # recompute: matches the contract's formula on the stored wrench
    assert main(["recompute", str(m), "--f-min", "1.5", "--k-min", "150"]) == 0
    assert "f_min_n 0.5 -> 1.5, k_min_n_per_m 200 -> 150" in capsys.readouterr().out
    r = open_dataset(m)
    params = StiffnessParams(f_min_n=1.5, k_min_n_per_m=150.0)
    ww, pos = np.asarray(r.arrays["wrench_world"][:]), np.asarray(r.arrays["tcp_pos"][:])
    k = adaptive_stiffness(ww[:, :3].astype(np.float64), params)
    np.testing.assert_allclose(r.arrays["stiffness"][:], k, rtol=1e-6)
    np.testing.assert_allclose(r.arrays["virtual_target"][:], virtual_target(pos, ww[:, :3], k), atol=1e-6)
    assert (
        r.attrs["stiffness_params"]["f_min_n"] == 1.5 and r.attrs["ingest_config"]["stiffness"]["k_min_n_per_m"] == 150
    )
    assert r.attrs["episodes"][0]["ingest_config"]["stiffness"]["f_min_n"] == 1.5
    assert [h["op"] for h in r.attrs["history"]] == ["merge", "remove", "recompute"]
    assert not _leftovers(tmp_path)
    # a later ingest is held to the new parameters: a conflicting flag is refused, and without
    # flags it takes them from the dataset
    assert main(["ingest", sources[1], "--out", str(m), "--no-progress", "--f-min", "1.0"]) == 2
    assert main(["ingest", sources[1], "--out", str(m), "--no-progress"]) == 0
    assert open_dataset(m).attrs["episodes"][-1]["ingest_config"]["stiffness"]["k_min_n_per_m"] == 150


def test_remove_needs_yes_without_terminal(base: Path, tmp_path: Path, capsys, monkeypatch) -> None:
    ds = _copy(base, tmp_path)
    before = content(ds)
    argv = ["remove", str(ds), "--episodes", "0"]
    with open(os.devnull) as no_terminal:
        monkeypatch.setattr(sys, "stdin", no_terminal)
        assert main(argv) == 2
    err = capsys.readouterr().err
    assert "pass --yes" in err and err.count("\n") == 1
    assert content(ds) == before
    # at a terminal (a real pseudo-terminal as stdin) it asks; "n" changes nothing, "y" removes
    for answer, rc, n_left in (("n", 1, 4), ("y", 0, 3)):
        master, slave = os.openpty()
        os.write(master, f"{answer}\n".encode())
        with open(slave) as terminal:
            monkeypatch.setattr(sys, "stdin", terminal)
            code = main(argv)
        os.close(master)
        out = capsys.readouterr().out
        assert code == rc and "remove 1 of" in out, out
        assert open_dataset(ds).n_episodes == n_left


def test_merge_refuses_other_stiffness_and_resizes_frames(base: Path, tmp_path: Path, capsys) -> None:
    other = tmp_path / "other.zarr"
    rec = tmp_path / "big.mcap"
    write_recording(rec, duration_s=2.0, image_wh=(64, 48))
    assert main(["ingest", str(rec), "--out", str(other), "--no-progress", "--f-max", "8"]) == 0
    with pytest.raises(DatasetError, match="run `irdp-data recompute`"):
        from irdp_data.dataset_ops import merge_datasets

        merge_datasets([base, other], tmp_path / "x.zarr")
    assert main(["recompute", str(other), "--f-max", "5"]) == 0
    out = tmp_path / "m.zarr"
    assert main(["merge", str(base), str(other), "--out", str(out)]) == 0
    assert "frames resized from 64x48 to 32x24" in capsys.readouterr().out
    m = open_dataset(out)
    assert m.n_episodes == 5 and m.arrays["camera0_rgb"].shape[1:] == (24, 32, 3)
    assert not (tmp_path / "x.zarr").exists() and not _leftovers(tmp_path)


def test_merge_refuses_frames_decoded_another_way(base: Path, tmp_path: Path, capsys) -> None:
    other = tmp_path / "full.zarr"  # `base` was ingested with the default, the scaled decoding
    rec = tmp_path / "big.mcap"
    write_recording(rec, duration_s=1.5, pose_hz=50.0, wrench_hz=200.0, image_wh=(64, 48))
    ingest = ["ingest", str(rec), "--out", str(other), "--no-progress", "--image-size", "32x24"]
    assert main([*ingest, "--no-jpeg-scaled-decode"]) == 0
    assert open_dataset(base).attrs["ingest_config"]["jpeg_scaled_decode"] is True
    before = content(base)
    assert main(["merge", str(base), str(other), "--out", str(tmp_path / "m.zarr")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "jpeg_scaled_decode False" in err[0] and "--no-jpeg-scaled-decode" in err[0]
    assert not (tmp_path / "m.zarr").exists() and content(base) == before


# --------------------------------------------------------------------------------------------
# Crashes: the operation runs in a child process that SIGKILLs itself at a named step.

_CHILD = """
import os, signal, sys
from irdp_data import dataset_ops
op, at, fallback, *paths = sys.argv[1:]
if fallback == "1":
    dataset_ops._exchange = lambda a, b: False  # the two-rename swap of systems without renameat2
def hook(step):
    if step == at:
        os.kill(os.getpid(), signal.SIGKILL)
if op == "remove":
    dataset_ops.remove_episodes(paths[0], "1,3", hook)
elif op == "recompute":
    dataset_ops.recompute_stiffness(paths[0], {"f_min_n": 2.0, "k_max_n_per_m": 5000.0}, hook)
else:
    dataset_ops.merge_datasets(paths[:-1], paths[-1], hook)
print("finished")
"""


def _run_child(op: str, at: str, paths: list[Path], fallback: bool = False) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-c", _CHILD, op, at, "1" if fallback else "0", *map(str, paths)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONUNBUFFERED": "1"})


@pytest.mark.parametrize(
    "op,at,fallback,after_crash",
    [
        ("remove", "copied 1", False, "old"),  # in the middle of building the new dataset
        ("remove", "marked", False, "old"),  # new complete, not swapped in yet: recovery finishes it
        pytest.param("remove", "swapped", False, "new", marks=pytest.mark.slow),  # old copy not deleted yet
        ("remove", "half-swapped", True, "none"),  # two-rename fallback, between its renames
        pytest.param("recompute", "copied 2", False, "old", marks=pytest.mark.slow),
        pytest.param("recompute", "marked", True, "old", marks=pytest.mark.slow),
        ("recompute", "swapped", False, "new"),
    ],
)
def test_crash_in_place(
    base: Path, uncrashed: dict, tmp_path: Path, op: str, at: str, fallback: bool, after_crash: str
) -> None:
    old = uncrashed["base"]
    new = uncrashed[op]
    assert new != old
    ds = _copy(base, tmp_path, "ds.zarr")
    res = _run_child(op, at, [ds], fallback)
    assert res.returncode == -signal.SIGKILL, res.stderr
    seen = {"old": old, "new": new}
    if after_crash == "none":
        assert not ds.exists()  # only with the fallback, for the instant between two renames
    else:
        assert content(ds) == seen[after_crash]  # a reader sees a whole dataset
    recover_edit(ds)  # what the next operation does first
    finished = {"copied 1": "old", "copied 2": "old"}.get(at, "new")
    assert content(ds) == seen[finished]
    assert not _leftovers(tmp_path), _leftovers(tmp_path)


@pytest.fixture(scope="module")
def uncrashed(base: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """What a reader sees of the base dataset, and of it after an uninterrupted remove / recompute."""
    from irdp_data.dataset_ops import recompute_stiffness, remove_episodes

    seen = {"base": content(base)}
    for op in ("remove", "recompute"):
        ref = _copy(base, tmp_path_factory.mktemp(op), "ref.zarr")
        if op == "remove":
            remove_episodes(ref, "1,3")
        else:
            recompute_stiffness(ref, {"f_min_n": 2.0, "k_max_n_per_m": 5000.0})
        seen[op] = content(ref)
    return seen


@pytest.mark.parametrize(
    "at,exists",
    [
        ("copied 1", False),
        pytest.param("built", False, marks=pytest.mark.slow),
        pytest.param("renamed", True, marks=pytest.mark.slow),
    ],
)
def test_crash_in_merge(base: Path, tmp_path: Path, at: str, exists: bool) -> None:
    other = tmp_path / "b.zarr"
    assert main(["filter", str(base), "--out", str(other), "--task", "flip"]) == 0
    shutil.copytree(base, tmp_path / "a.zarr")
    before = [content(tmp_path / "a.zarr"), content(other)]
    out = tmp_path / "m.zarr"
    res = _run_child("merge", at, [tmp_path / "a.zarr", other, out])
    assert res.returncode == -signal.SIGKILL, res.stderr
    assert [content(tmp_path / "a.zarr"), content(other)] == before  # inputs untouched
    assert out.exists() == exists
    if exists:
        assert open_dataset(out).n_episodes == 4  # the flip episode is a duplicate
    recover_edit(out)
    assert not _leftovers(tmp_path)
    if not exists:  # the merge can simply be run again
        assert main(["merge", str(tmp_path / "a.zarr"), str(other), "--out", str(out)]) == 0
        assert open_dataset(out).n_episodes == 4


def test_selection_errors_are_one_line(base: Path, tmp_path: Path, capsys) -> None:
    assert main(["filter", str(base), "--out", str(tmp_path / "x.zarr"), "--task", "pour"]) == 2
    err = capsys.readouterr().err
    assert "no episode has task pour; the dataset has wipe (3 episodes), flip (1 episodes)" in err
    assert main(["remove", str(base), "--episodes", "9", "--yes"]) == 2
    assert "out of range" in capsys.readouterr().err
    with pytest.raises(ConfigError):
        from irdp_data.selection import parse_episode_spec

        parse_episode_spec("a-b", 3)
    assert not (tmp_path / "x.zarr").exists()
