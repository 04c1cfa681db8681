"""`python -m pipelines.demo`: a failing stage is the toolkit's one-line error and exit 2, not a SystemExit."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipelines.demo import main


def test_a_failing_stage_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--out", str(tmp_path / "demo"), "--task", "no_such_task"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "error: demo: stage 'record demonstrations in MuJoCo' failed with exit code 2"
    assert not any("Traceback" in line for line in err)
