"""The reproduction pipeline: table layout, method selection, and (slow) one resumable end-to-end run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipelines.reproduce import TABLES, main, methods_for, render_tables


def test_methods_follow_the_tables_and_hole_insert_needs_only_table_one() -> None:
    assert methods_for("box_flip") == ["dp", "implicitrdp", "no_ssl_no_vrr", "no_ssl", "aux_none", "aux_force", "eps", "sample", "rot6d"]
    assert methods_for("hole_insert") == ["dp", "implicitrdp"]
    assert methods_for("switch_toggle", only=["rot6d", "dp"]) == ["dp", "rot6d"]


def test_tables_have_the_papers_layout_and_mark_missing_cells() -> None:
    results = {"box_flip": {"dp": {"n_success": 1, "n_trials": 10}, "implicitrdp": {"n_success": 7, "n_trials": 10}}}
    md = render_tables(results)
    assert [line for line in md.splitlines() if line.startswith("### Table")] == [
        f"### Table {t.key}: {t.caption}" for t in TABLES
    ]
    assert "| Method | Box Flipping | Switch Toggling | Hole Inserting |" in md
    assert "| DP | 1/10 | — | — |" in md
    assert "| RDP | not yet run | not yet run | not yet run |" in md
    assert "| ImplicitRDP (Ours) | 7/10 | — | — |" in md
    assert "| Virtual Target Prediction (Ours) | 7/10 | — |" in md  # the same run fills every table's own row
    assert "| ImplicitRDP (6D Rotation) | — | — |" in md


def test_bad_arguments_fail_with_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["--tasks", "box_flip,peel", "--out", str(tmp_path)]) == 2
    assert "--tasks: expected names from box_flip, switch_toggle, hole_insert" in capsys.readouterr().err
    assert main(["--methods", "rdp", "--out", str(tmp_path)]) == 2
    assert "--methods: expected names from" in capsys.readouterr().err


@pytest.mark.slow
def test_reduced_pipeline_end_to_end_and_resumes(tmp_path: Path) -> None:
    """Two demos, two training steps, one trial per method: every stage runs, a rerun skips all."""
    args = ["--tasks", "box_flip", "--methods", "dp,implicitrdp", "--episodes", "2", "--max-steps", "2", "--trials", "1",
            "--work", str(tmp_path / "work"), "--out", str(tmp_path / "results")]  # fmt: skip
    assert main(args) == 0
    res = json.loads((tmp_path / "results" / "results.json").read_text())
    assert set(res["results"]["box_flip"]) == {"dp", "implicitrdp"}
    assert res["results"]["box_flip"]["implicitrdp"]["mode"] == "closed_loop"
    assert res["results"]["box_flip"]["dp"]["mode"] == "receding"
    tables = (tmp_path / "results" / "tables.md").read_text()
    assert "reduced schedule" in tables and "| RDP | not yet run |" in tables
    stamp = (tmp_path / "work" / "eval" / "box_flip" / "dp" / "results.json").stat().st_mtime_ns
    timings = json.loads((tmp_path / "work" / "timings.json").read_text())
    assert main(args) == 0  # everything is done: nothing is recomputed
    assert (tmp_path / "work" / "eval" / "box_flip" / "dp" / "results.json").stat().st_mtime_ns == stamp
    assert json.loads((tmp_path / "work" / "timings.json").read_text()) == timings


def test_attention_comparison_figure_uses_table_three_methods(tmp_path: Path) -> None:
    from pipelines.reproduce import plot_attention_comparison

    att = {"t_s": [0.1 * i for i in range(30)], "visual": [0.3] * 30, "force": [0.5] * 30}
    assert plot_attention_comparison("box_flip", {"dp": {}}, tmp_path / "none.png") is None  # the U-Net has no attention
    path = plot_attention_comparison("box_flip", {"implicitrdp": {"attention_first_trial": att}, "aux_none": {"attention_first_trial": att}},
                                     tmp_path / "att.png")  # fmt: skip
    assert path is not None and path.read_bytes()[:4] == b"\x89PNG"
