"""The reproduction pipeline: table layout, method selection, and (slow) one resumable end-to-end run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipelines.reproduce import main
from pipelines.stats import fisher_p
from pipelines.tables import TABLES, methods_for, render_tables


def test_methods_follow_the_tables_and_hole_insert_needs_only_table_one() -> None:
    assert methods_for("box_flip") == [
        "dp",
        "rdp",
        "implicitrdp",
        "no_ssl_no_vrr",
        "no_ssl",
        "aux_none",
        "aux_force",
        "eps",
        "sample",
        "vpred",
        "rot6d",
    ]
    assert methods_for("hole_insert") == ["dp", "rdp", "implicitrdp"]
    assert methods_for("switch_toggle", only=["rot6d", "dp"]) == ["dp", "rot6d"]


def test_tables_have_the_papers_layout_and_mark_missing_cells() -> None:
    results = {
        "box_flip": {
            "dp": {"n_success": 1, "n_trials": 10, "n_failure_force": 6, "n_timeout": 3},
            "implicitrdp": {"n_success": 7, "n_trials": 10, "n_failure_force": 3, "n_timeout": 0},
        }
    }
    md = render_tables(results)
    assert [line for line in md.splitlines() if line.startswith("### Table")] == [
        f"### Table {t.key}: {t.caption}" for t in TABLES
    ]
    assert "| Method | Box Flipping | Switch Toggling | Hole Inserting |" in md
    # 1/10 against 7/10: two-sided Fisher exact p = 0.0198 (hypergeometric sum, by hand)
    assert "| DP | 1/10 (6 / 3), p 0.02 | — | — |" in md
    assert "| RDP | — | — | — |" in md
    assert "| ImplicitRDP (Ours) | 7/10 (3 / 0) | — | — |" in md
    assert "| Virtual Target Prediction (Ours) | 7/10 (3 / 0) | — |" in md  # the same run fills every table's own row
    assert "| ImplicitRDP (6D Rotation) | — | — |" in md
    assert "per set of 20" not in md  # no trials listed: no per-set line


def test_table_one_counts_ours_per_set_of_twenty_seeds() -> None:
    from pipelines.tables import successes_per_set

    # seeds out of order; successes on 1000000-19: 18, on 1000020-39: 20
    trials = [{"seed": 1_000_000 + i, "success": i not in (3, 11)} for i in reversed(range(40))]
    res = {"n_success": 38, "n_trials": 40, "trials": trials}
    assert successes_per_set(res) == [18, 20]
    assert successes_per_set({"trials": trials[:30]}) == [sum(i not in (3, 11) for i in range(10, 30))]
    md = render_tables({"hole_insert": {"implicitrdp": res}})
    assert "ImplicitRDP (Ours) per set of 20 seeds, in seed order: Hole Inserting 18/20 + 20/20" in md
    assert successes_per_set({"successes_per_20": [17, 19]}) == [17, 19]  # as results.json keeps them


def test_fisher_p_is_the_two_sided_exact_test() -> None:
    assert fisher_p(5, 5, 5, 5) == pytest.approx(1.0)
    assert fisher_p(10, 10, 0, 10) == pytest.approx(2 / 184756)  # only the two extreme tables: 2 / C(20, 10)
    assert fisher_p(1, 10, 7, 10) == pytest.approx(fisher_p(7, 10, 1, 10))


def test_bad_arguments_fail_with_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main(["--tasks", "box_flip,peel", "--out", str(tmp_path)]) == 2
    assert "--tasks: expected names from box_flip, switch_toggle, hole_insert" in capsys.readouterr().err
    assert main(["--methods", "peel_policy", "--out", str(tmp_path)]) == 2
    assert "--methods: expected names from" in capsys.readouterr().err


@pytest.mark.slow
def test_reduced_pipeline_end_to_end_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Two demos, two training steps, one trial per method: every stage runs, a rerun skips all;
    with --jobs 2 the same trials."""
    args = [
        "--tasks",
        "box_flip",
        "--methods",
        "dp,implicitrdp",
        "--episodes",
        "2",
        "--max-steps",
        "2",
        "--trials",
        "1",
        "--work",
        str(tmp_path / "work"),
        "--out",
        str(tmp_path / "results"),
    ]
    assert main(args) == 0
    # the second cell's progress line keeps the pipeline's prefix after the first cell's tools set theirs
    assert "reproduce: [" in capsys.readouterr().err.split("box_flip / implicitrdp")[0].rsplit("\n", 1)[-1]
    res = json.loads((tmp_path / "results" / "results.json").read_text())
    assert set(res["results"]["box_flip"]) == {"dp", "implicitrdp"}
    assert res["results"]["box_flip"]["implicitrdp"]["mode"] == "closed_loop"
    assert res["results"]["box_flip"]["dp"]["mode"] == "receding"
    tables = (tmp_path / "results" / "tables.md").read_text()
    assert "reduced schedule" in tables and "| RDP | — |" in tables
    stamp = (tmp_path / "work" / "eval" / "box_flip" / "dp" / "results.json").stat().st_mtime_ns
    timings = json.loads((tmp_path / "work" / "timings.json").read_text())
    assert main(args) == 0  # everything is done: nothing is recomputed
    assert (tmp_path / "work" / "eval" / "box_flip" / "dp" / "results.json").stat().st_mtime_ns == stamp
    assert json.loads((tmp_path / "work" / "timings.json").read_text()) == timings

    # two cells at once in worker processes: the same trials, trial for trial
    parallel = [*args[:-4], "--work", str(tmp_path / "work2"), "--out", str(tmp_path / "results2"), "--jobs", "2"]
    assert main(parallel) == 0

    def outcomes(work: str, method: str) -> list[tuple[int, bool, str, int]]:
        res = json.loads((tmp_path / work / "eval" / "box_flip" / method / "results.json").read_text())
        return [(t["seed"], t["success"], t["reason"], t["steps"]) for t in res["trials"]]

    for method in ("dp", "implicitrdp"):
        assert outcomes("work2", method) == outcomes("work", method)


def test_the_row_of_the_schedules_own_parameterisation_is_ours_cell(tmp_path: Path) -> None:
    """Table IV's sample row trains the reduced preset's own configuration: it is Ours' cell, not a
    second training; on the default preset (v-prediction) it is the v row instead."""
    from pipelines.reproduce import _same_as_ours

    assert _same_as_ours("sample", "reduced") and not _same_as_ours("vpred", "reduced")
    assert _same_as_ours("vpred", "default") and not _same_as_ours("sample", "default")
    assert not _same_as_ours("implicitrdp", "reduced") and not _same_as_ours("eps", "reduced")
    work, out = tmp_path / "work", tmp_path / "results"
    path = work / "eval" / "box_flip" / "implicitrdp" / "results.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"n_success": 12, "n_trials": 20, "n_failure_force": 1, "n_timeout": 7}))
    base = ["--tasks", "box_flip", "--stages", "tables", "--work", str(work), "--out", str(out)]
    assert main([*base, "--methods", "sample"]) == 0
    assert not (work / "eval" / "box_flip" / "sample").exists()
    res = json.loads((out / "results.json").read_text())["results"]["box_flip"]
    assert res["sample"] == {**res["implicitrdp"], "same_configuration_as": "implicitrdp"}
    assert (
        "| ImplicitRDP (sample-prediction) | 12/20 (1 / 7), Ours' run (the same configuration) |"
        in (out / "tables.md").read_text()
    )


def test_a_failing_cell_in_a_worker_stops_the_pipeline(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--jobs 2: a training that fails in its worker process is the pipeline's one-line error, exit 2,
    and no tables are written."""
    argv = ["--tasks", "box_flip", "--methods", "dp,implicitrdp", "--stages", "train,eval,tables", "--jobs", "2"]
    assert main([*argv, "--work", str(tmp_path / "work"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "irdp-train failed with exit" in err and "train_box_flip_" in err
    assert not (tmp_path / "out").exists()


def test_attention_comparison_figure_uses_table_three_methods(tmp_path: Path) -> None:
    from pipelines.reproduce_report import plot_attention_comparison

    att = {"t_s": [0.1 * i for i in range(30)], "visual": [0.3] * 30, "force": [0.5] * 30}
    assert (
        plot_attention_comparison("box_flip", {"dp": {}}, tmp_path / "none.png") is None
    )  # the U-Net has no attention
    path = plot_attention_comparison(
        "box_flip",
        {"implicitrdp": {"attention_first_trial": att}, "aux_none": {"attention_first_trial": att}},
        tmp_path / "att.png",
    )
    assert path is not None and path.read_bytes()[:4] == b"\x89PNG"


def test_methods_run_later_merge_into_the_earlier_tables(tmp_path: Path) -> None:
    """`--methods rdp` adds its cells to OUT/results.json of an earlier run of the same schedule."""
    work, out = tmp_path / "work", tmp_path / "results"

    def evaluated(task: str, method: str, n: int) -> None:
        path = work / "eval" / task / method / "results.json"
        path.parent.mkdir(parents=True)
        path.write_text(
            json.dumps({"n_success": n, "n_trials": 20, "n_failure_force": 1, "n_timeout": 20 - n - 1, "mode": "x"})
        )

    evaluated("box_flip", "dp", 2)
    evaluated("box_flip", "implicitrdp", 12)
    base = ["--tasks", "box_flip", "--stages", "tables", "--work", str(work), "--out", str(out)]
    assert main([*base, "--methods", "dp,implicitrdp"]) == 0
    first = json.loads((out / "results.json").read_text())
    evaluated("box_flip", "rdp", 7)
    (
        work / "eval" / "box_flip" / "dp" / "results.json"
    ).unlink()  # not in this run's work dir: kept from the earlier run
    assert main([*base, "--methods", "rdp"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert {m: r["n_success"] for m, r in res["results"]["box_flip"].items()} == {"dp": 2, "implicitrdp": 12, "rdp": 7}
    assert res["command"] == first["command"] and [r["methods"] for r in res["merged_runs"]] == [["rdp"]]
    tables = (out / "tables.md").read_text()
    assert (
        "| DP | 2/20 (1 / 17), p 0.0022 | — | — |" in tables
        and "| RDP | 7/20 (1 / 12), p 0.2 | — | — |" in tables
        and "| ImplicitRDP (Ours) | 12/20 (1 / 7) | — | — |" in tables
    )
    assert "- cells of rdp from `python -m pipelines.reproduce" in tables
    assert main([*base, "--methods", "rdp", "--max-steps", "10"]) == 2  # another schedule: refused, nothing written
    assert json.loads((out / "results.json").read_text()) == res


def test_a_stage_runs_in_process_with_its_output_in_its_log(tmp_path: Path) -> None:
    """_run calls the tool's main(argv) here: Python and file-descriptor output go to the stage's
    log (not to the terminal), the time is recorded, a failing tool is a StageError naming the log."""

    import torch

    from irdp_data.errors import StageError
    from pipelines.reproduce import _run, _stage_threads

    log = tmp_path / "logs" / "tasks.log"
    _run("irdp-sim", ["tasks"], log, tmp_path, "tasks")
    text = log.read_text()
    assert text.startswith("$ irdp-sim tasks\n") and "box_flip" in text and "hole_insert" in text
    assert json.loads((tmp_path / "timings.json").read_text())["tasks"] >= 0
    with pytest.raises(StageError, match=r"irdp-data failed with exit 2 \(log: .*info\.log\)"):
        _run("irdp-data", ["info", str(tmp_path / "missing.zarr")], tmp_path / "info.log", tmp_path, "info")
    assert "error: " in (tmp_path / "info.log").read_text()
    with pytest.raises(StageError, match="exit 2"):  # argparse's refusal is an exit code too
        _run("irdp-train", ["--no-such-flag"], tmp_path / "train.log", tmp_path, "train")
    assert "unrecognized arguments: --no-such-flag" in (tmp_path / "train.log").read_text()
    before = torch.get_num_threads()
    with _stage_threads():
        torch.set_num_threads(1)  # as the evaluation stage does
    assert torch.get_num_threads() == before  # the next stage starts from the default again


def test_settings_come_from_a_config_file_set_and_flags(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--config, --set and the flags resolve into ReproduceConfig; a bad value stops before any stage."""
    from irdp_data.config import config_from_args
    from pipelines.reproduce import ReproduceConfig, build_parser

    f = tmp_path / "reproduce.yaml"
    f.write_text("tasks: switch_toggle\nmethods: dp\nepisodes: 3\nstages: record\n")
    args = build_parser().parse_args(["--config", str(f), "--set", "trials=2", "--episodes", "4"])
    cfg = config_from_args(ReproduceConfig, args)
    assert (cfg.tasks, cfg.methods, cfg.episodes, cfg.trials, cfg.max_steps) == ("switch_toggle", "dp", 4, 2, None)
    assert main(["--config", str(f), "--schedule", "huge", "--work", str(tmp_path / "w")]) == 2
    assert "--schedule: expected one of full, reduced, got 'huge'" in capsys.readouterr().err
    assert not (tmp_path / "w").exists()


def test_the_schedule_records_hole_insert_with_its_teacher_errors(tmp_path: Path) -> None:
    """The record stage passes the schedule's injected teacher error of each task, and only that kind."""
    work = tmp_path / "work"
    argv = ["--tasks", "hole_insert,box_flip", "--episodes", "2", "--stages", "record", "--work", str(work)]
    assert main(argv) == 0
    hole_log = (work / "logs" / "record_hole_insert.log").read_text().splitlines()[0]
    assert "--perturb 0.5 --perturb-kinds touch_off" in hole_log
    assert "--perturb-kinds on_top" in (work / "logs" / "record_box_flip.log").read_text().splitlines()[0]
    kinds = {
        d["kind"]
        for ep in json.loads((work / "demos" / "hole_insert" / "summary.json").read_text())
        for d in ep["perturbations"]
    }
    assert kinds <= {"touch_off"}


def test_hard_variant_goes_to_its_own_folders_and_records_hard(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """--variant hard: OUT results/hard and WORK runs/reproduce_hard by default, the variant named in the
    tables' header; the record stage passes --variant to irdp-sim record."""
    monkeypatch.chdir(tmp_path)
    evaluated = tmp_path / "runs" / "reproduce_hard" / "eval" / "box_flip" / "implicitrdp" / "results.json"
    evaluated.parent.mkdir(parents=True)
    evaluated.write_text(json.dumps({"n_success": 9, "n_trials": 20, "task_variant": "hard"}))
    assert main(["--variant", "hard", "--stages", "tables"]) == 0
    tables = (tmp_path / "results" / "hard" / "tables.md").read_text()
    assert "- task variant: **hard**" in tables and "| ImplicitRDP (Ours) | 9/20 | — | — |" in tables
    assert json.loads((tmp_path / "results" / "hard" / "results.json").read_text())["variant"] == "hard"
    assert not (tmp_path / "results" / "tables.md").exists()  # the nominal tables are not touched
    argv = ["--variant", "hard", "--tasks", "box_flip", "--episodes", "1", "--stages", "record"]
    assert main(argv) == 0
    log = tmp_path / "runs" / "reproduce_hard" / "logs" / "record_box_flip.log"
    assert "--variant hard" in log.read_text().splitlines()[0]
    assert main(["--set", "variant=medium", "--stages", "tables"]) == 2
    assert "variant: expected one of ['nominal', 'hard'], got 'medium'" in capsys.readouterr().err
    assert main(["--latency-ms", "fast", "--stages", "tables"]) == 2
    assert "--latency-ms: expected SLOW[,FAST] milliseconds" in capsys.readouterr().err


def test_a_latency_run_has_its_own_cells_and_tables(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """--latency-ms 100: cells from WORK/eval_lat100, tables to results/latency_100 (the 0 ms tables
    untouched), and an evaluation made without latency is not taken for one with it."""
    from pipelines.reproduce import ReproduceConfig, _same_conditions

    monkeypatch.chdir(tmp_path)
    for folder, n in (("eval", 15), ("eval_lat100", 9)):
        path = tmp_path / "runs" / "reproduce" / folder / "box_flip" / "implicitrdp" / "results.json"
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps({"n_success": n, "n_trials": 20}))
    assert main(["--latency-ms", "100", "--stages", "tables"]) == 0
    tables = (tmp_path / "results" / "latency_100" / "tables.md").read_text()
    assert "| ImplicitRDP (Ours) | 9/20 | — | — |" in tables and "`--latency-ms 100`" in tables
    assert not (tmp_path / "results" / "tables.md").exists()
    plain = {"config": {"variant": "nominal", "disturb": False, "latency_ms": "0"}}
    assert _same_conditions(plain, ReproduceConfig()) and _same_conditions({}, ReproduceConfig())
    assert not _same_conditions(plain, ReproduceConfig(latency_ms="100"))
    assert not _same_conditions(plain, ReproduceConfig(variant="hard"))
    assert _same_conditions({"config": {"latency_ms": "100,0"}}, ReproduceConfig(latency_ms="100"))


def test_a_disturbed_run_has_its_own_tables(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """--variant hard --disturb: cells from WORK/eval_disturb, tables to results/hard/disturb (the
    undisturbed hard tables untouched)."""
    monkeypatch.chdir(tmp_path)
    for folder, n in (("eval", 15), ("eval_disturb", 7)):
        path = tmp_path / "runs" / "reproduce_hard" / folder / "box_flip" / "implicitrdp" / "results.json"
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps({"n_success": n, "n_trials": 20, "task_variant": "hard"}))
    assert main(["--variant", "hard", "--stages", "tables"]) == 0
    assert main(["--variant", "hard", "--disturb", "--stages", "tables"]) == 0
    assert "| ImplicitRDP (Ours) | 7/20 | — | — |" in (tmp_path / "results/hard/disturb/tables.md").read_text()
    assert "| ImplicitRDP (Ours) | 15/20 | — | — |" in (tmp_path / "results/hard/tables.md").read_text()


def test_progress_lines_reach_stderr_when_run_as_a_module(tmp_path: Path) -> None:
    """`python -m pipelines.reproduce` logs each cell's progress on stderr (its logger is named,
    not `__main__`), the tables' path on stdout."""
    import subprocess
    import sys

    argv = [sys.executable, "-m", "pipelines.reproduce", "--variant", "hard", "--methods", "dp", "--stages", "tables"]
    done = subprocess.run([*argv, "--work", "w", "--out", "o"], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "reproduce: [" in done.stderr and "box_flip / dp" in done.stderr
    assert done.stdout.strip() == "tables: o/tables.md"
