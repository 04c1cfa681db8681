"""`irdp-data import-lerobot`: export -> import gives the source's arrays back (images within the
video codec's loss), through the store's episode commit; options and bad input."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from lerobot_data import VIDEO_MEAN_ABS_TOLERANCE, frame_errors, info

from irdp_data.cli import main
from irdp_data.compliance import StiffnessParams, adaptive_stiffness, virtual_target
from irdp_data.export.lerobot import LerobotExportConfig, export_lerobot
from irdp_data.store import open_dataset


@pytest.fixture(scope="module")
def rolled_export(sim_dataset, tmp_path_factory):
    """An export whose files roll over after every episode (and chunks after every file), so the
    import has to follow chunk/file indices: episode 1 lives in chunk-001/file-000."""
    out = tmp_path_factory.mktemp("rolled") / "lr"
    cfg = LerobotExportConfig(chunks_size=1, data_files_size_in_mb=1e-4, video_files_size_in_mb=1e-4)
    return export_lerobot(sim_dataset, out, cfg, progress=False)


def _import(src, out, *flags):
    return main(["import-lerobot", str(src), "--out", str(out), "--no-progress", *flags])


def test_round_trip(sim_dataset, rolled_export, tmp_path, capsys):
    assert (rolled_export / "data/chunk-001/file-000.parquet").is_file()
    assert (rolled_export / "videos/observation.images.camera0/chunk-001/file-000.mp4").is_file()
    out = tmp_path / "back.zarr"
    assert _import(rolled_export, out) == 0
    src, back = open_dataset(sim_dataset), open_dataset(out)
    np.testing.assert_array_equal(back.episode_ends, src.episode_ends)
    assert back.keys == src.keys
    n = src.n_steps
    a = {k: src.arrays[k][:n] for k in src.keys}
    b = {k: back.arrays[k][:n] for k in back.keys}
    # stored as LeRobot stores them (float32), so these come back bit for bit
    for key in ("tcp_pos", "wrench_tcp"):
        np.testing.assert_array_equal(b[key], a[key], err_msg=key)
    np.testing.assert_allclose(b["tcp_quat"], a["tcp_quat"], atol=1e-7)  # re-normalised
    # recomputed from float32 inputs (the source computed them in float64): float32 rounding
    np.testing.assert_allclose(b["wrench_world"], a["wrench_world"], atol=1e-5)
    np.testing.assert_allclose(b["stiffness"], a["stiffness"], rtol=1e-5)
    np.testing.assert_allclose(b["virtual_target"], a["virtual_target"], atol=1e-6)
    # LeRobot's float32 seconds since the episode start + the start irdp wrote
    np.testing.assert_allclose(b["timestamp"], a["timestamp"], rtol=0, atol=1e-5)
    errors = frame_errors(b["camera0_rgb"], a["camera0_rgb"])
    assert errors.max() < VIDEO_MEAN_ABS_TOLERANCE, errors.max()
    prov = back.episode_info(1)
    assert (
        prov["format"] == "lerobot-v3.0" and prov["source"].endswith("#episode=1") and prov["task"] == "hole_insert"
    )  # the sim's label, carried through
    assert back.attrs["ingest_config"]["rate_hz"] == 10.0 and back.attrs["stiffness_params"]["k_min_n_per_m"] == 200.0

    # importing again is a no-op; the dataset is unchanged
    capsys.readouterr()
    assert _import(rolled_export, out) == 0
    said = capsys.readouterr().out
    assert "0 episode(s) imported" in said and "2 already present" in said
    assert open_dataset(out).n_episodes == 2


def test_stiffness_recomputed_with_given_params_and_no_camera(sim_dataset, rolled_export, tmp_path, capsys):
    out = tmp_path / "soft.zarr"
    assert _import(rolled_export, out, "--no-camera", "--k-min", "100", "--f-max", "2") == 0
    back, src = open_dataset(out), open_dataset(sim_dataset)
    assert "camera0_rgb" not in back.keys and back.attrs["ingest_config"]["no_camera"] is True
    params = StiffnessParams(k_min_n_per_m=100.0, f_max_n=2.0)
    w = back.arrays["wrench_world"][:].astype(np.float64)
    k = adaptive_stiffness(w[:, :3], params)
    np.testing.assert_allclose(back.arrays["stiffness"][:], k, rtol=1e-6)
    vt = virtual_target(back.arrays["tcp_pos"][:], w[:, :3], k)
    np.testing.assert_allclose(back.arrays["virtual_target"][:], vt, atol=1e-6)
    assert not np.allclose(back.arrays["stiffness"][:], src.arrays["stiffness"][:])  # the sim presses past 2 N
    # a later import into it with other parameters is refused (every episode shares them), naming
    # the flags that match; without stiffness flags it takes the dataset's (here: all present)
    capsys.readouterr()
    assert _import(rolled_export, out, "--no-camera", "--k-min", "300") == 2
    assert "--f-max 2 --k-min 100 would match" in capsys.readouterr().err
    assert _import(rolled_export, out, "--no-camera") == 0
    assert "2 already present" in capsys.readouterr().out
    assert open_dataset(out).n_episodes == 2


def _rewrite_state_wxyz_and_world_wrench(root):
    """Make the export look like another user's dataset: quaternion w first, wrench in world axes."""
    for path in sorted((root / "data").glob("chunk-*/file-*.parquet")):
        t = pq.read_table(path)

        def vectors(name, t=t):
            col = t.column(name).combine_chunks()
            return col.flatten().to_numpy().reshape(len(col), col.type.list_size)

        state = vectors("observation.state")[:, [0, 1, 2, 6, 3, 4, 5]]
        world = vectors("observation.wrench_world")
        for name, value in (("observation.state", state), ("observation.wrench", world)):
            arr = pa.FixedSizeListArray.from_arrays(pa.array(value.reshape(-1), pa.float32()), value.shape[1])
            t = t.set_column(t.column_names.index(name), name, arr)
        pq.write_table(t, path)


def test_key_and_frame_options(sim_dataset, rolled_export, tmp_path):
    import shutil

    other = tmp_path / "other"
    shutil.copytree(rolled_export, other)
    _rewrite_state_wxyz_and_world_wrench(other)
    out = tmp_path / "other.zarr"
    assert _import(other, out, "--no-camera", "--quat-order", "wxyz", "--wrench-frame", "world") == 0
    back, src = open_dataset(out), open_dataset(sim_dataset)
    np.testing.assert_allclose(back.arrays["tcp_quat"][:], src.arrays["tcp_quat"][:], atol=1e-7)
    np.testing.assert_array_equal(back.arrays["wrench_world"][:], src.arrays["wrench_world"][:])
    np.testing.assert_allclose(back.arrays["wrench_tcp"][:], src.arrays["wrench_tcp"][:], atol=1e-5)


def test_bad_input_is_one_line(rolled_export, tmp_path, capsys):
    out = tmp_path / "x.zarr"
    assert _import(rolled_export, out, "--wrench-key", "observation.ft") == 2
    err = capsys.readouterr().err.strip()
    assert "observation.ft" in err and "info.json" in err and "\n" not in err
    assert _import(tmp_path / "nowhere", out) == 2
    assert "not a LeRobot dataset" in capsys.readouterr().err
    assert _import(rolled_export, out, "--pos-start", "3") == 2  # state too narrow for a pose there
    assert "shape [7]" in capsys.readouterr().err
    assert not out.exists()
    assert info(rolled_export)["total_episodes"] == 2
