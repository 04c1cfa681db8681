"""Training on a subset of a labelled dataset: --episodes / --task / --success-only, and the
refusal of a mixed-task dataset without a selection."""

from __future__ import annotations

from pathlib import Path

import pytest
from synthetic import synthetic_episode, train_argv

from irdp_data.errors import ConfigError
from irdp_data.selection import Selection, parse_episode_spec, select_episodes
from irdp_data.store import DatasetWriter
from irdp_model.train import main
from irdp_model.windows import training_episodes

LABELS = [
    ("box_flip", True),
    ("box_flip", False),
    ("wipe", True),
    ("box_flip", True),
    ("wipe", None),
    ("box_flip", True),
]


@pytest.fixture(scope="module")
def mixed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sel") / "mixed.zarr"
    with DatasetWriter(path) as ds:
        for e, (task, ok) in enumerate(LABELS):
            prov = {"source": f"s{e}", "sha256": f"{e:064d}", "task": task, "success": ok, "tags": []}
            with ds.episode(prov) as ep:
                ep.append(synthetic_episode(30, e, (24, 24)))
    return path


def test_episode_spec() -> None:
    assert parse_episode_spec("0-3,5,-1", 10) == [0, 1, 2, 3, 5, 9]
    assert parse_episode_spec("2-2, 7", 8) == [2, 7]
    for bad, match in (("0-12", "out of range"), ("x", "expected indices"), ("5-2", "backwards"), (",", "expected")):
        with pytest.raises(ConfigError, match=match):
            parse_episode_spec(bad, 10)


def test_select_and_refuse(mixed: Path) -> None:
    eps = [{"task": t, "success": s} for t, s in LABELS]
    assert select_episodes(eps, Selection(task="box_flip", success_only=True)) == [0, 3, 5]
    assert select_episodes(eps, Selection(episodes="0-3", task="wipe")) == [2]
    assert select_episodes(eps, Selection(success_only=True)) == [0, 2, 3, 5]
    with pytest.raises(ConfigError, match="no episode has task pour; the dataset has box_flip"):
        select_episodes(eps, Selection(task="pour"))
    assert training_episodes(mixed, Selection(task="box_flip", success_only=True)) == [0, 3, 5]
    assert training_episodes(mixed, Selection(), any_task=True) == list(range(6))
    with pytest.raises(ConfigError, match=r"several tasks: box_flip \(4 episodes\), wipe \(2 episodes\)"):
        training_episodes(mixed, Selection())
    with pytest.raises(ConfigError, match="several tasks"):
        training_episodes(mixed, Selection(episodes="0-2"))


def test_train_cli_selection(mixed: Path, tiny_overrides, tmp_path: Path, capsys) -> None:
    assert main(train_argv(mixed, tmp_path / "r0", tiny_overrides, "--max-steps", "1")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "box_flip (4 episodes), wipe (2 episodes)" in err and "--task" in err
    run = tmp_path / "r1"
    assert main(train_argv(mixed, run, tiny_overrides, "--max-steps", "1", "--task", "box_flip", "--success-only")) == 0
    assert "training on 3 of 6 episodes" in capsys.readouterr().err  # a progress note: stderr
    saved = (run / "config.yaml").read_text()
    assert "task: box_flip" in saved and "success_only: true" in saved
