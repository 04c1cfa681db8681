"""irdp-data replay --checkpoint --actions-out: the runner's targets on the replayed rows."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1] / "data"))
from recording_factory import write_recording  # noqa: E402

from irdp_data.store import open_dataset  # noqa: E402
from irdp_model.inference import InferenceConfig, ObsRow, make_runner  # noqa: E402
from irdp_model.policy import Policy  # noqa: E402
from pipelines.data_cli import main  # noqa: E402


def test_replay_writes_the_runners_targets_for_the_ingested_rows(tmp_path: Path, tiny_checkpoint: Path) -> None:
    rec, ds = tmp_path / "r.mcap", tmp_path / "d.zarr"
    write_recording(rec, duration_s=1.5, latency_s={"camera": 0.08})
    assert main(["ingest", str(rec), "--out", str(ds), "--no-progress", "--image-size", "24x24"]) == 0
    rows_out, actions_out = tmp_path / "rows.npz", tmp_path / "a.npz"
    assert (
        main(
            [
                "replay",
                str(rec),
                "--dataset",
                str(ds),
                "--checkpoint",
                str(tiny_checkpoint),
                "--seed",
                "3",
                "--rows-out",
                str(rows_out),
                "--actions-out",
                str(actions_out),
            ]
        )
        == 0
    )
    targets = np.load(actions_out)
    ep = open_dataset(ds).episode(0)
    runner = make_runner(Policy.load(tiny_checkpoint), InferenceConfig(seed=3))
    runner.reset(3)
    want = [
        runner.act(ObsRow(ep["camera0_rgb"][i], ep["tcp_pos"][i], ep["tcp_quat"][i], ep["wrench_tcp"][i]))
        for i in range(len(ep["timestamp"]))
    ]
    assert targets["pos_m"].shape == (len(want), 3)
    np.testing.assert_array_equal(targets["pos_m"], np.stack([t.pos_m for t in want]))
    np.testing.assert_array_equal(targets["refreshed"], [t.refreshed for t in want])


def test_replay_without_a_checkpoint_refuses_actions_out(tmp_path: Path, capsys) -> None:
    rec = tmp_path / "r.mcap"
    write_recording(rec, duration_s=0.5)
    assert (
        main(["replay", str(rec), "--rows-out", str(tmp_path / "x.npz"), "--actions-out", str(tmp_path / "a.npz")]) == 2
    )
    assert "--actions-out: expected --checkpoint" in capsys.readouterr().err


def test_a_trained_checkpoint_carries_the_ingest_configuration(tmp_path: Path) -> None:
    """ingest -> irdp-train -> replay with the checkpoint alone: its stored ingest configuration
    gives the dataset's rows, and the policy's targets come with them."""
    import json

    from tiny_policies import TINY

    from irdp_data.live import LiveObservations
    from irdp_model.train import main as train

    recs = [tmp_path / f"r{i}.mcap" for i in range(2)]
    for i, rec in enumerate(recs):
        write_recording(rec, duration_s=2.5 + 0.5 * i)
    ds = tmp_path / "d.zarr"
    ingest = ["ingest", *map(str, recs), "--out", str(ds), "--no-progress", "--image-size", "24x24"]
    assert main([*ingest, "--wrench-sign", "-1"]) == 0
    sets = [f"{s}.{k}={json.dumps(v)}" for s, values in TINY.items() for k, v in values.items()]
    sets += ["train.workers=0", "train.batch_size=4"]
    args = ["--data", str(ds), "--out", str(tmp_path / "run"), "--no-progress", "--max-steps", "2"]
    assert train(args + [a for s in sets for a in ("--set", s)]) == 0
    ckpt = tmp_path / "run" / "last"
    live = LiveObservations.from_checkpoint(ckpt)
    assert live.cfg.wrench_sign == -1 and live.cfg.image_size == (24, 24)
    rows_out, actions_out = tmp_path / "rows.npz", tmp_path / "a.npz"
    replay = ["replay", str(recs[1]), "--checkpoint", str(ckpt), "--rows-out", str(rows_out)]
    assert main([*replay, "--actions-out", str(actions_out)]) == 0
    stored, replayed = open_dataset(ds).episode(1), np.load(rows_out)
    for key, value in stored.items():
        assert np.array_equal(replayed[key], value), key
    assert np.load(actions_out)["pos_m"].shape == (len(stored["timestamp"]), 3)
