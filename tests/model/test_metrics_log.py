"""Training logs: TensorBoard event files beside metrics.jsonl hold the same scalars; --wandb without wandb is one line."""

import importlib.util
import json

import pytest
from synthetic import train_argv

from irdp_model.metrics_log import MetricsLogger
from irdp_model.train import main

pytest.importorskip("tensorboard")  # the `test` extra installs it


def _events(run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run), size_guidance={"scalars": 0})  # 0: keep every event
    acc.Reload()
    return acc


def test_tensorboard_scalars_equal_metrics_jsonl(tiny_dataset, tiny_overrides, tmp_path, capsys):
    tiny_overrides["train"]["val_every"] = 3
    run = tmp_path / "run"
    assert main(train_argv(tiny_dataset, run, tiny_overrides, "--max-steps", "6")) == 0
    assert f"TensorBoard: tensorboard --logdir {run}" in capsys.readouterr().out
    assert list(run.glob("events.out.tfevents.*"))
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    acc = _events(run)
    for tag in ("loss", "grad_norm", "lr", "val_loss", "val_pos_err_mm"):
        want = [(r["step"], r[tag]) for r in rows if tag in r]
        got = [(e.step, e.value) for e in acc.Scalars(tag)]
        assert [s for s, _ in got] == [s for s, _ in want] and len(want) >= 2, tag
        assert [v for _, v in got] == pytest.approx([v for _, v in want], rel=1e-6), tag  # float32 in the event file
    assert len(acc.Scalars("loss")) == 6


def test_resume_purges_events_after_the_checkpoint(tmp_path):
    with MetricsLogger(tmp_path) as log:
        for step in range(1, 6):
            log.log(step, {"loss": float(step)})
    with MetricsLogger(tmp_path, resume_step=3) as log:  # a run resumed from its step-3 checkpoint
        for step in range(4, 7):
            log.log(step, {"loss": 10.0 * step, "note": "text stays in the JSON only"})
    assert [(e.step, e.value) for e in _events(tmp_path).Scalars("loss")] == [
        (1, 1),
        (2, 2),
        (3, 3),
        (4, 40),
        (5, 50),
        (6, 60),
    ]


@pytest.mark.skipif(importlib.util.find_spec("wandb") is not None, reason="wandb installed: no network in tests")
def test_wandb_without_the_package_is_one_line(tiny_dataset, tiny_overrides, tmp_path, capsys):
    assert main(train_argv(tiny_dataset, tmp_path / "run", tiny_overrides, "--max-steps", "2", "--wandb", "irdp")) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: --wandb irdp: the wandb package is not installed (pip install wandb)"
    assert not (tmp_path / "run").exists()  # stopped before anything was built or written
