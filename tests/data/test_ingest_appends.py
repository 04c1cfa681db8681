"""Appending to a dataset: a setting the user does not give comes from the dataset (its
stiffness parameters, also after `recompute`; its image size, grid rate and camera); one given
that conflicts with it is refused in one line naming the flag that would match."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from recording_factory import write_recording

from irdp_data.cli import main
from irdp_data.compliance import StiffnessParams, adaptive_stiffness
from irdp_data.store import open_dataset


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    tmp = tmp_path_factory.mktemp("appends")
    paths = [tmp / f"r{i}.mcap" for i in range(2)]
    for i, path in enumerate(paths):
        write_recording(path, duration_s=1.5 + 0.2 * i, pose_hz=50.0, wrench_hz=200.0)
    return paths


def _ingest(rec: Path, out: Path, *flags: str) -> int:
    return main(["ingest", str(rec), "--out", str(out), "--no-progress", *flags])


def test_an_append_after_recompute_takes_the_datasets_stiffness(recordings, tmp_path, capsys) -> None:
    ds = tmp_path / "ds.zarr"
    assert _ingest(recordings[0], ds) == 0
    assert main(["recompute", str(ds), "--f-max", "8", "--k-min", "500"]) == 0
    assert _ingest(recordings[1], ds) == 0
    back = open_dataset(ds)
    params = StiffnessParams(f_max_n=8.0, k_min_n_per_m=500.0)
    assert back.n_episodes == 2 and back.attrs["ingest_config"]["stiffness"] == vars(params)
    second = back.episode(1, ["wrench_world", "stiffness"])
    expected = adaptive_stiffness(second["wrench_world"][:, :3].astype(np.float64), params)
    np.testing.assert_allclose(second["stiffness"], expected, rtol=1e-6)


def test_a_conflicting_stiffness_flag_names_the_flags_that_match(recordings, tmp_path, capsys) -> None:
    ds = tmp_path / "ds.zarr"
    assert _ingest(recordings[0], ds) == 0
    assert main(["recompute", str(ds), "--f-max", "8", "--k-min", "500"]) == 0
    capsys.readouterr()
    assert _ingest(recordings[1], ds, "--k-min", "300") == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--k-min 500" in err and "--f-max 8" in err and "would match" in err, err
    assert open_dataset(ds).n_episodes == 1
    assert _ingest(recordings[1], ds, "--k-min", "500", "--f-max", "8") == 0  # flags that agree
    assert open_dataset(ds).n_episodes == 2


def test_an_append_without_image_size_takes_the_datasets(recordings, tmp_path, capsys) -> None:
    ds = tmp_path / "ds.zarr"
    assert _ingest(recordings[0], ds, "--image-size", "16x12") == 0
    assert _ingest(recordings[1], ds) == 0
    back = open_dataset(ds)
    assert back.n_episodes == 2 and back.arrays["camera0_rgb"].shape[1:] == (12, 16, 3)
    capsys.readouterr()
    rec = tmp_path / "r2.mcap"
    write_recording(rec, duration_s=1.2, pose_hz=50.0, wrench_hz=200.0)
    assert _ingest(rec, ds, "--image-size", "8x6") == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--image-size 16x12 would match" in err, err
    assert open_dataset(ds).n_episodes == 2


def test_an_append_without_rate_or_no_camera_takes_the_datasets(recordings, tmp_path, capsys) -> None:
    ds, alone = tmp_path / "ds.zarr", tmp_path / "alone.zarr"
    assert _ingest(recordings[0], ds, "--no-camera", "--rate", "5") == 0
    assert _ingest(recordings[1], ds) == 0  # no flags: the dataset's 5 Hz, no camera
    assert _ingest(recordings[1], alone, "--no-camera", "--rate", "5") == 0
    back, ref = open_dataset(ds), open_dataset(alone)
    assert back.n_episodes == 2 and "camera0_rgb" not in back.keys
    assert back.episode_info(1)["ingest_config"]["rate_hz"] == 5.0
    second, want = back.episode(1), ref.episode(0)
    assert second.keys() == want.keys()
    for key in want:
        np.testing.assert_array_equal(second[key], want[key], err_msg=key)
    np.testing.assert_allclose(np.diff(second["timestamp"]), 0.2, atol=1e-6)


def test_a_conflicting_rate_or_camera_names_the_flags_that_match(recordings, tmp_path, capsys) -> None:
    force_only, with_camera = tmp_path / "f.zarr", tmp_path / "c.zarr"
    assert _ingest(recordings[0], force_only, "--no-camera", "--rate", "5") == 0
    assert _ingest(recordings[0], with_camera) == 0
    capsys.readouterr()
    refused = [
        (force_only, ("--rate", "10"), "--rate 5 would match"),
        (force_only, ("--camera-topic", "/camera/image/compressed"), "--no-camera would match"),
        (with_camera, ("--no-camera",), "no --no-camera would match"),
        (with_camera, ("--rate", "20"), "--rate 10 would match"),
    ]
    for ds, flags, match in refused:
        assert _ingest(recordings[1], ds, *flags) == 2, flags
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and match in err, err
    assert open_dataset(force_only).n_episodes == open_dataset(with_camera).n_episodes == 1
    assert _ingest(recordings[1], with_camera) == 0  # no flags: the dataset's camera and 10 Hz
    assert open_dataset(with_camera).n_episodes == 2
