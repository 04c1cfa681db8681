"""`irdp-data export --format dp`: read back with zarr 2.18 the way diffusion_policy's
ReplayBuffer.copy_from_path does, in a separate environment; arrays equal the source."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from venvs import cached_venv, run_in

from irdp_data.cli import main
from irdp_data.store import open_dataset

# What ReplayBuffer.copy_from_path does with zarr 2.x: zarr.open(path, 'r'), then copy_from_store
# (meta arrays with [:], data arrays with [:]) or zarr.copy_store into a MemoryStore (backend zarr).
READ_LIKE_REPLAY_BUFFER = """
import json, sys
import numpy as np, zarr, numcodecs
path, out = sys.argv[1], sys.argv[2]
group = zarr.open(path, 'r')
src_root = zarr.group(group.store)
arrays = {'meta/episode_ends': src_root['meta']['episode_ends'][:]}
for key in src_root['data'].keys():
    arrays['data/' + key] = src_root['data'][key][:]
mem = zarr.MemoryStore()
zarr.copy_store(group.store, mem, source_path='/data', dest_path='/data')
zarr.copy_store(group.store, mem, source_path='/meta', dest_path='/meta')
copied = zarr.group(mem)
same = all(np.array_equal(copied['data'][k][:], arrays['data/' + k]) for k in src_root['data'].keys())
dgroup = zarr.open_group(zarr.DirectoryStore(path), mode='r')
np.savez(out, **arrays)
print(json.dumps({
    'zarr': zarr.__version__, 'copy_store_equal': same, 'ends_again': dgroup['meta/episode_ends'][:].tolist(),
    'compressors': {k: repr(a.compressor) for k, a in src_root['data'].arrays()},
    'chunks': {k: list(a.chunks) for k, a in src_root['data'].arrays()},
}))
"""


@pytest.fixture(scope="module")
def zarr2_python() -> Path:
    return cached_venv("zarr2", ["zarr==2.18.*"])


def test_export_reads_with_zarr2_like_replay_buffer(sim_dataset, tmp_path, zarr2_python):
    out = tmp_path / "dp.zarr"
    assert main(["export", str(sim_dataset), "--format", "dp", "--out", str(out), "--no-progress"]) == 0
    report = json.loads(run_in(zarr2_python, READ_LIKE_REPLAY_BUFFER, str(out), str(tmp_path / "read.npz")))
    assert report["zarr"].startswith("2.18.")
    read = dict(np.load(tmp_path / "read.npz"))

    src = open_dataset(sim_dataset)
    n = src.n_steps
    np.testing.assert_array_equal(read["meta/episode_ends"], src.episode_ends)
    assert report["ends_again"] == src.episode_ends.tolist() and report["copy_store_equal"]
    assert sorted(read) == sorted(["meta/episode_ends", "data/action"] + [f"data/{k}" for k in src.keys])
    for key in src.keys:
        value = read[f"data/{key}"]
        assert value.dtype == src.arrays[key].dtype, key
        np.testing.assert_array_equal(value, src.arrays[key][:n], err_msg=key)
    # ReplayBuffer's default codec, one frame per image chunk
    assert set(report["compressors"].values()) == {"Blosc(cname='lz4', clevel=5, shuffle=NOSHUFFLE, blocksize=0)"}
    assert report["chunks"]["camera0_rgb"] == [1, 48, 48, 3]

    # action[t] = [tcp_pos, tcp_quat] at row t+1 of the same episode; an episode's last row repeats itself
    action = read["data/action"]
    assert action.shape == (n, 7) and action.dtype == np.float32
    pose = np.concatenate([src.arrays["tcp_pos"][:n], src.arrays["tcp_quat"][:n]], axis=1)
    for i in range(src.n_episodes):
        sl = src.episode_slice(i)
        np.testing.assert_array_equal(action[sl.start : sl.stop - 1], pose[sl.start + 1 : sl.stop])
        np.testing.assert_array_equal(action[sl.stop - 1], pose[sl.stop - 1])


def test_bad_input_is_one_line_and_leaves_out_alone(sim_dataset, tmp_path, capsys):
    assert main(["export", str(tmp_path / "missing.zarr"), "--format", "dp", "--out", str(tmp_path / "x.zarr")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "missing.zarr" in err and "\n" not in err
    assert not (tmp_path / "x.zarr").exists()

    out = tmp_path / "dp.zarr"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert main(["export", str(sim_dataset), "--format", "dp", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "already exists" in err and "--overwrite" in err and "\n" not in err
    assert (out / "keep.txt").read_text() == "mine"

    assert main(["export", str(sim_dataset), "--format", "dp", "--out", str(out), "--overwrite", "--no-progress"]) == 0
    assert not (out / "keep.txt").exists() and (out / ".zgroup").is_file()
    assert not list(tmp_path.glob(".dp.zarr.*"))  # no staging folder left behind

    # --out onto (or into) the source is refused even with --overwrite: it would delete the source
    for target in (sim_dataset, sim_dataset / "sub"):
        assert main(["export", str(sim_dataset), "--format", "dp", "--out", str(target), "--overwrite"]) == 2
        assert "its source" in capsys.readouterr().err
    assert open_dataset(sim_dataset).n_episodes == 2
