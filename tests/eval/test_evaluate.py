"""irdp-eval in the real MuJoCo tasks: the observation pipeline matches the ingest, and the loop writes its files."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from irdp_data.ingest import ingest_files
from irdp_data.ingest_config import IngestConfig
from irdp_data.store import open_dataset
from pipelines.evaluate import (
    EvalConfig,
    ObservationAdapter,
    checkpoint_scaled_decode,
    evaluate,
    main,
    policy_facts,
)
from pipelines.sim.env import make_env
from pipelines.sim.record import CAMERA_RATE_HZ, record_episode
from viewer.rrd import read_rrd


@pytest.fixture(scope="module")
def switch_seed_4(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    """Seed 4 of switch_toggle (40x32 camera) recorded, and the observations of its scripted
    teacher replayed in a fresh environment, one per control step and the last."""
    import copy

    env = make_env("switch_toggle", seed=4, image_size=(40, 32), camera_rate_hz=CAMERA_RATE_HZ)
    path = tmp_path_factory.mktemp("switch") / "switch_toggle_00004.mcap"
    record_episode(env, 4, path)
    obs = env.reset(4)
    teacher = env.task.make_teacher(env)
    seen = [copy.deepcopy(obs)]
    while True:
        res = env.step(*teacher.act(obs))
        obs = res.obs
        seen.append(copy.deepcopy(obs))
        if res.done:
            return path, seen


@pytest.mark.parametrize(
    ("wrench_key", "wrench_mean_s", "scaled"),
    [("wrench_tcp", 0.0, None), ("wrench_world", 0.02, None), ("wrench_tcp", 0.0, False)],
)
def test_policy_inputs_equal_what_the_ingest_stored(
    tmp_path: Path, switch_seed_4: tuple[Path, list], wrench_key: str, wrench_mean_s: float, scaled: bool | None
) -> None:
    """Replay the scripted teacher of a recorded seed: the adapter's rows equal the dataset's rows
    (the 40x32 camera stored at 20x16: decoded at half size by default, in full when told)."""
    recording, observations = switch_seed_4
    data = tmp_path / "d.zarr"
    ingest_files(
        [recording],
        data,
        IngestConfig(image_size=(20, 16), wrench_mean_s=wrench_mean_s, jpeg_scaled_decode=scaled),
        progress=False,
    )
    ep = open_dataset(data).episode(0)
    adapter = ObservationAdapter(wrench_key, (20, 16), 90, wrench_mean_s, scaled_decode=scaled is not False)
    rows = [adapter.row(obs, use_images=True) for obs in observations]
    n = len(ep["tcp_pos"])
    assert len(rows) == n
    np.testing.assert_array_equal(np.stack([r.image for r in rows]), ep["camera0_rgb"])
    np.testing.assert_allclose(np.stack([r.tcp_pos_m for r in rows]), ep["tcp_pos"], atol=1e-6)
    np.testing.assert_allclose(np.stack([r.wrench for r in rows]), ep[wrench_key], atol=1e-4)


def test_eval_loop_runs_a_checkpoint_and_writes_its_results(tmp_path: Path, tiny_checkpoint: Path) -> None:
    cfg = EvalConfig(
        task="box_flip", trials=2, seed_base=500, camera_size=(32, 32), max_seconds=0.8, strip_trials=2, rerun=True
    )
    out = tmp_path / "eval"
    summary = evaluate(tiny_checkpoint, cfg, out, progress=False)
    res = json.loads((out / "results.json").read_text())
    assert res["n_trials"] == 2 and [t["seed"] for t in res["trials"]] == [500, 501]
    assert res["mode"] == "closed_loop" and res["method"] == "implicitrdp"
    for t in res["trials"]:  # an untrained policy does not flip the box in 0.8 s: the time limit ends it
        assert not t["success"] and t["failure"] and "time limit 0.8 s" in t["reason"] and t["steps"] == 8
    assert res["n_success"] + res["n_timeout"] + res["n_failure_force"] <= 2 and summary["n_success"] == 0
    md = (out / "results.md").read_text()
    assert "| implicitrdp | box_flip | 0/2 |" in md and "| 500 | failure | time limit 0.8 s reached | 8 |" in md
    for name in ("wrench/trial_000.png", "wrench/trial_001.png", "strip.png", "attention.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    entities = read_rrd(out / "rollout.rrd")  # the first rollout, read back from the Rerun file
    assert {"camera/rgb", "world/tcp", "plots/force_world_n"} <= set(entities)
    # the same seeds give the same rollouts (seeded noise, deterministic physics)
    again = evaluate(
        tiny_checkpoint,
        EvalConfig(**{**cfg.__dict__, "plots": False, "rerun": False}),
        tmp_path / "again",
        progress=False,
    )
    assert [t["max_force_n"] for t in again["trials"]] == [t["max_force_n"] for t in res["trials"]]
    # plots change no scored trial: those run on the incremental runner either way; the attention
    # figure's data comes from a second runner, recording, on the first seed
    runner, facts = policy_facts(tiny_checkpoint, cfg, None, "cpu")
    assert runner.incremental and not facts["attention_runner"].incremental
    assert facts["attention_runner"].cfg.record_attention
    assert len(res["attention_first_trial"]["force"]) == 8 and again["attention_first_trial"]["force"] == []


def test_cli_refuses_seeds_that_were_recorded_and_bad_checkpoints(
    tmp_path: Path, tiny_checkpoint: Path, capsys
) -> None:
    env = make_env("box_flip", seed=7, image_size=(32, 32), camera_rate_hz=CAMERA_RATE_HZ)
    env.task.max_duration_s = 0.3
    # a file name that does not carry the seed: the recording's irdp_sim metadata record does
    record_episode(env, 7, tmp_path / "take_a.mcap")
    ingest_files([tmp_path / "take_a.mcap"], tmp_path / "d.zarr", IngestConfig(), progress=False)
    rc = main(
        [
            "--checkpoint",
            str(tiny_checkpoint),
            "--task",
            "box_flip",
            "--trials",
            "2",
            "--seed-base",
            "6",
            "--data",
            str(tmp_path / "d.zarr"),
            "--out",
            str(tmp_path / "e"),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "overlap the recorded seeds" in err and "Traceback" not in err
    assert not (tmp_path / "e" / "results.json").exists()
    rc = main(["--checkpoint", str(tmp_path), "--task", "box_flip", "--out", str(tmp_path / "e"), "--no-progress"])
    assert rc == 2 and "not an irdp checkpoint (missing config.json)" in capsys.readouterr().err


def test_rollout_recording_uses_the_datasets_stiffness_parameters(tmp_path: Path, tiny_checkpoint: Path) -> None:
    """--data with non-default ACP parameters: the rollout's k_adp follows them, not the paper's defaults."""
    from irdp_data.compliance import StiffnessParams, adaptive_stiffness

    env = make_env("box_flip", seed=7, image_size=(32, 32), camera_rate_hz=CAMERA_RATE_HZ)
    env.task.max_duration_s = 0.3
    record_episode(env, 7, tmp_path / "box_flip_00007.mcap")
    params = StiffnessParams(f_min_n=0.2, f_max_n=2.0, k_min_n_per_m=300.0, k_max_n_per_m=8000.0, k_high_n_per_m=9000.0)
    ingest_files(
        [tmp_path / "box_flip_00007.mcap"], tmp_path / "d.zarr", IngestConfig(stiffness=params), progress=False
    )
    cfg = EvalConfig(
        task="box_flip", trials=1, seed_base=500, camera_size=(32, 32), max_seconds=0.5, plots=False, rerun=True
    )
    evaluate(tiny_checkpoint, cfg, tmp_path / "eval", data=tmp_path / "d.zarr", progress=False)
    entities = read_rrd(tmp_path / "eval" / "rollout.rrd")

    def series(entity: str) -> np.ndarray:
        (column,) = entities[entity].temporal.values()
        return np.array([np.ravel(v) for v in column.values], np.float64)

    force_world = series("plots/force_world_n")  # (n, 3): Fx, Fy, Fz per step
    k = series("plots/stiffness_n_per_m")[:, 0]
    assert force_world.shape == (len(k), 3) and len(k) >= 4
    np.testing.assert_allclose(k, adaptive_stiffness(force_world, params), rtol=1e-6)
    assert not np.allclose(k, adaptive_stiffness(force_world))  # the defaults would give other values


def test_without_data_the_jpeg_decoding_follows_the_checkpoints_dataset(tmp_path: Path, tiny_checkpoint: Path) -> None:
    found = []
    for stored in ({"jpeg_scaled_decode": False}, {"jpeg_scaled_decode": True}, {"rate_hz": 10.0}, None):
        ckpt = tmp_path / f"ckpt{len(found)}"
        shutil.copytree(tiny_checkpoint, ckpt)
        meta = json.loads((ckpt / "config.json").read_text())
        meta.pop("ingest_config", None)
        if stored is not None:
            meta["ingest_config"] = stored
        (ckpt / "config.json").write_text(json.dumps(meta))
        found.append(checkpoint_scaled_decode(ckpt))
    # off, on, a dataset from before the key (off), a checkpoint from before irdp-train stored
    # the configuration (what an ingest does now: on); a served policy: on
    assert found == [False, True, False, True] and checkpoint_scaled_decode(None) is True


def test_variant_and_disturbances_reach_the_env(tmp_path: Path, tiny_checkpoint: Path) -> None:
    """--variant hard and --disturb reach make_env: the hard task, and one push per seed."""
    from irdp_data.errors import ConfigError
    from pipelines.evaluation.run import make_task_env

    env = make_task_env(EvalConfig(variant="hard", disturb=True), (32, 32))
    assert env.task.variant == "hard" and env.disturbance is not None
    env.close()
    env = make_task_env(EvalConfig(task="switch_toggle", max_seconds=2.0), (32, 32))  # nominal: today's env
    assert env.task.max_duration_s == 2.0
    env.close()
    with pytest.raises(ConfigError, match="--variant: expected one of nominal, hard, got 'x'"):
        EvalConfig(variant="x")
