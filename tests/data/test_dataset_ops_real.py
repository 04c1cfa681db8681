"""The dataset operations on datasets ingested from the shared real recordings (ROS 1 bags)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from irdp_data.cli import main
from irdp_data.store import open_dataset


@pytest.mark.slow
def test_operations_on_real_recordings(real_recordings: Path, tmp_path: Path, capsys) -> None:
    push, wipe = tmp_path / "push.zarr", tmp_path / "wipe.zarr"
    pnpush = [str(real_recordings / f"pnpush_{n}.bag") for n in ("St_block_Test_st_1", "Al_block_Test_metal_1")]
    assert (
        main(
            [
                "ingest",
                *pnpush,
                "--out",
                str(push),
                "--no-camera",
                "--no-progress",
                "--wrench-topic",
                "/netft_data",
                "--pose-topic",
                "/tip_pose",
                "--task",
                "push",
                "--tag",
                "abb",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "ingest",
                str(real_recordings / "tera_iiwa_forearm_r2.bag"),
                "--out",
                str(wipe),
                "--no-camera",
                "--no-progress",
                "--task",
                "wipe",
                "--success",
                "false",
            ]
        )
        == 0
    )
    lab = tmp_path / "lab.zarr"
    assert main(["merge", str(push), str(wipe), "--out", str(lab)]) == 0
    ds = open_dataset(lab)
    assert [e["task"] for e in ds.attrs["episodes"]] == ["push", "push", "wipe"]
    ok = tmp_path / "ok.zarr"
    assert main(["filter", str(lab), "--out", str(ok), "--task", "push"]) == 0
    assert open_dataset(ok).n_episodes == 2
    assert main(["filter", str(lab), "--out", str(tmp_path / "none.zarr"), "--task", "wipe", "--success-only"]) == 2
    wipe_rows = np.asarray(ds.episode(2, ["tcp_pos"])["tcp_pos"])
    assert main(["remove", str(lab), "--episodes", "0", "--yes"]) == 0
    assert main(["recompute", str(lab), "--f-min", "2", "--f-max", "20"]) == 0
    r = open_dataset(lab)
    assert r.n_episodes == 2 and r.attrs["stiffness_params"]["f_max_n"] == 20.0
    np.testing.assert_array_equal(r.episode(1, ["tcp_pos"])["tcp_pos"], wipe_rows)
    assert float(np.min(r.arrays["stiffness"][:])) > float(np.min(ds.arrays["stiffness"][:]))
    assert [h["op"] for h in r.attrs["history"]] == ["merge", "remove", "recompute"]
