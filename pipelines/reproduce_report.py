"""What a reproduction writes to OUT: tables.md, results.json (merged with an earlier run's cells when
asked) and the commit-ready figures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from irdp_data.errors import ConfigError
from pipelines.tables import ATTENTION_METHODS, TABLES, TASK_TITLES, render_tables, successes_per_set

__all__ = ["plot_attention_comparison", "copy_figures", "merge_previous", "write_outputs"]


def plot_attention_comparison(task: str, results: dict[str, dict[str, Any]], path: Path) -> Path | None:
    """The paper's attention figure for Table III's methods: first-layer attention to visual (solid)
    and force (dashed) tokens over each method's first evaluation rollout, window 10."""
    from pipelines.evaluation.plots import figure, smooth

    series = [
        (results[m]["attention_first_trial"], label, color)
        for m, label, color in ATTENTION_METHODS
        if results.get(m, {}).get("attention_first_trial", {}).get("t_s")
    ]
    if not series:
        return None
    fig = figure(7.0, 3.2)
    ax = fig.subplots()
    for att, label, color in series:
        ax.plot(att["t_s"], smooth(att["visual"]), color=color, lw=1.5, label=f"{label}: visual")
        ax.plot(att["t_s"], smooth(att["force"]), color=color, lw=1.5, ls="--", label=f"{label}: force")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("summed attention weight")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(
        f"{TASK_TITLES[task]}: first-layer attention, mean over heads, queries, DDIM steps (window 10)", fontsize=8
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def copy_figures(work: Path, out: Path, results: dict[str, dict[str, Any]]) -> list[str]:
    """Small, commit-ready figures in OUT/figures: the attention comparison per task, and strips and
    wrench curves of Table I's methods (every method's are in WORK/eval/<task>/<method>/)."""
    import shutil

    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for task, by_method in results.items():
        att = plot_attention_comparison(task, by_method, fig_dir / f"{task}_attention.png")
        if att is not None:
            written.append(att.name)
        for method in (m for _, m in TABLES[0].rows if m in by_method):
            src = work / "eval" / task / method
            for name, dst in (
                ("strip.png", f"{task}_{method}_strip.png"),
                ("wrench/trial_000.png", f"{task}_{method}_wrench_trial0.png"),
            ):
                if (src / name).is_file():
                    shutil.copyfile(src / name, fig_dir / dst)
                    written.append(dst)
    return written


def merge_previous(
    out: Path, results: dict[str, dict[str, Any]], meta: dict[str, Any], only: list[str]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Cells of `only` from this run over OUT/results.json of an earlier run of the same schedule;
    the header keeps the earlier run's command and revision and lists this one's."""
    prev_file = out / "results.json"
    if not prev_file.is_file():
        return results, meta
    prev = json.loads(prev_file.read_text())
    if prev.get("schedule_detail") != meta["schedule_detail"]:
        raise ConfigError(
            f"{prev_file}: written with another schedule ({prev.get('schedule_detail')!r}); "
            f"its cells cannot share a table with this run's ({meta['schedule_detail']!r})"
        )
    merged = {task: dict(by) for task, by in prev.get("results", {}).items()}
    for task, by in results.items():
        merged.setdefault(task, {}).update(by)
    this = {"methods": only, **{k: meta[k] for k in ("command", "git_revision", "finished_utc")}}
    runs = [r for r in prev.get("merged_runs", []) if r["methods"] != only] + [
        this
    ]  # a rerun of the same methods replaces its record
    keep = {k: prev[k] for k in ("command", "git_revision", "finished_utc", "wall_s") if k in prev}
    timings = {**prev.get("stage_wall_s_by_key", {}), **meta["stage_wall_s_by_key"]}
    return merged, {
        **meta,
        **keep,
        "merged_runs": runs,
        "stage_wall_s_by_key": timings,
        "stage_wall_s": sum(timings.values()),
    }


CELL_KEYS = (
    "n_success",
    "n_trials",
    "n_failure_force",
    "n_timeout",
    "checkpoint_step",
    "mean_latency_ms",
    "p99_latency_ms",
    "mode",
    "same_configuration_as",  # a row whose training is Ours' own configuration: Ours' cell
)


def _cells_json(results: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """results.json's cells: the counts of each evaluation, and Ours' successes per set of 20 seeds."""
    return {
        task: {
            m: {k: r[k] for k in CELL_KEYS if k in r}
            | ({"successes_per_20": sets} if (sets := successes_per_set(r)) else {})
            for m, r in by.items()
        }
        for task, by in results.items()
    }


def _tables_head(meta: dict[str, Any]) -> list[str]:
    """tables.md's header: the command, revision, schedule, time, and the merged runs."""
    head = [
        "# Reproduction of the paper's Tables I-IV in the MuJoCo tasks",
        "",
        f"- command: `{meta['command']}`",
        f"- git revision: {meta['git_revision']}",
        f"- schedule: **{meta['schedule']}** ({meta['schedule_detail']})",
        f"- finished: {meta['finished_utc']}; stage time summed over all (resumed or parallel) invocations: "
        f"{meta['stage_wall_s'] / 60:.1f} min (per stage in results.json, `stage_wall_s_by_key`)",
        "- cells: successes / trials on held-out seeds (force-limit failures / time-outs), p: two-sided Fisher "
        "exact test against ImplicitRDP's cell; '—' = not run in this schedule.",
        "",
    ]
    if meta.get("variant", "nominal") != "nominal" or meta.get("disturb"):
        extra = f"- task variant: **{meta.get('variant', 'nominal')}**" + (
            ", with disturbances" if meta.get("disturb") else ""
        )
        head.insert(-2, extra)
    if meta.get("latency_ms"):
        head.insert(-2, f"- evaluated with compute latency `--latency-ms {meta['latency_ms']}` (docs/evaluation.md)")
    for run in meta.get("merged_runs", []):
        head.insert(
            -2,
            f"- cells of {', '.join(run['methods'])} from `{run['command']}` at {run['git_revision']} "
            f"(finished {run['finished_utc']}), merged into the earlier run's",
        )
    if meta["schedule"] != "full":
        head += [
            "**This is a reduced schedule** (small network, short training) so that it fits the shared 2-core",
            "CPU; its numbers are not comparable to the paper's real-robot results.",
            "",
        ]
    return head


def write_outputs(out: Path, results: dict[str, dict[str, Any]], meta: dict[str, Any], work: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    figures = copy_figures(work, out, results)
    (out / "results.json").write_text(json.dumps({**meta, "results": _cells_json(results)}, indent=1))
    # with the figures of a merged earlier run
    figures = sorted(set(figures) | {p.name for p in (out / "figures").glob("*.png")})
    tail = ["### Figures", "", *[f"- `figures/{name}`" for name in figures], ""] if figures else []
    (out / "tables.md").write_text("\n".join(_tables_head(meta)) + render_tables(results) + "\n" + "\n".join(tail))
