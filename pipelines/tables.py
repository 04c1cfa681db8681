"""The paper's Tables I-IV as data (rows, methods, tasks, the paper's numbers), the schedules that fill
them, and their markdown: what `python -m pipelines.reproduce` computes, apart from how it runs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pipelines.stats import fisher_p

__all__ = [
    "TABLES",
    "SCHEDULES",
    "TASK_TITLES",
    "TEACHER_ERRORS",
    "OURS",
    "SET_SIZE",
    "ATTENTION_METHODS",
    "Schedule",
    "Table",
    "methods_for",
    "render_tables",
    "successes_per_set",
]

NOT_YET_RUN = "not yet run"


@dataclass(frozen=True)
class Table:
    """One of the paper's tables: rows (label, method or None for a row this toolkit lacks) x tasks."""

    key: str
    caption: str
    tasks: tuple[str, ...]
    rows: tuple[tuple[str, str | None], ...]
    paper: dict[str, tuple[str, ...]]  # the paper's real-robot numbers, row label -> cells (for reference)


TABLES: tuple[Table, ...] = (
    Table(
        "I",
        "Success Rate Compared with Baseline Methods",
        ("box_flip", "switch_toggle", "hole_insert"),
        (("DP", "dp"), ("RDP", "rdp"), ("ImplicitRDP (Ours)", "implicitrdp")),
        {
            "DP": ("0/20", "8/20", "0/20"),
            "RDP": ("16/20", "10/20", "5/20"),
            "ImplicitRDP (Ours)": ("18/20", "18/20", "8/20"),
        },
    ),
    Table(
        "II",
        "Comparison between Open-loop and Closed-loop Control",
        ("box_flip", "switch_toggle"),
        (
            ("ImplicitRDP w.o. SSL and VRR", "no_ssl_no_vrr"),
            ("ImplicitRDP w.o. SSL", "no_ssl"),
            ("ImplicitRDP (Ours)", "implicitrdp"),
        ),
        {
            "ImplicitRDP w.o. SSL and VRR": ("6/20", "5/20"),
            "ImplicitRDP w.o. SSL": ("4/20", "15/20"),
            "ImplicitRDP (Ours)": ("18/20", "18/20"),
        },
    ),
    Table(
        "III",
        "Comparison of Different Auxiliary Tasks",
        ("box_flip", "switch_toggle"),
        (("None", "aux_none"), ("Force Prediction", "aux_force"), ("Virtual Target Prediction (Ours)", "implicitrdp")),
        {
            "None": ("6/20", "6/20"),
            "Force Prediction": ("8/20", "10/20"),
            "Virtual Target Prediction (Ours)": ("18/20", "18/20"),
        },
    ),
    Table(
        "IV",
        "Ablation Study on Learning Stability",
        ("box_flip", "switch_toggle"),
        (
            ("ImplicitRDP (ε-prediction)", "eps"),
            ("ImplicitRDP (sample-prediction)", "sample"),
            ("ImplicitRDP (v-prediction)", "vpred"),
            ("ImplicitRDP (6D Rotation)", "rot6d"),
            ("ImplicitRDP (Ours)", "implicitrdp"),
        ),
        {
            "ImplicitRDP (ε-prediction)": ("9/20", "18/20"),
            "ImplicitRDP (sample-prediction)": ("7/20", "14/20"),
            "ImplicitRDP (6D Rotation)": ("16/20", "12/20"),
            "ImplicitRDP (Ours)": ("18/20", "18/20"),
        },
    ),
)

TASK_TITLES = {"box_flip": "Box Flipping", "switch_toggle": "Switch Toggling", "hole_insert": "Hole Inserting"}


@dataclass(frozen=True)
class Schedule:
    """How much work each stage does."""

    episodes: int  # demonstrations recorded per task
    image_size: str  # camera WIDTHxHEIGHT of the recordings (and of the evaluation renders)
    preset: str  # irdp-train preset
    max_steps: int | None  # training steps per method (None: the preset's)
    batch_size: int | None  # None: the preset's
    trials: int  # evaluation trials per method and task
    # injected teacher errors per task (irdp-sim record --perturb PROB --perturb-kinds KINDS), so that
    # the demonstrations hold the recoveries a person's would: task -> (chance per episode, kinds)
    teacher_errors: tuple[tuple[str, float, str], ...] = ()

    def record_flags(self, task: str) -> list[str]:
        return [
            f
            for t, prob, kinds in self.teacher_errors
            if t == task
            for f in ("--perturb", str(prob), "--perturb-kinds", kinds)
        ]


# Each chosen alone on validation seeds 900000-199 against the same schedule without it (results/README.md):
# box_flip on_top 192/200 vs 181/200, switch_toggle overpress in every demonstration 188/200 (in half 182/200)
# vs 167/200, hole_insert touch_off 199/200 vs 192/200
TEACHER_ERRORS = (("box_flip", 0.5, "on_top"), ("switch_toggle", 1.0, "overpress"), ("hole_insert", 0.5, "touch_off"))
SCHEDULES: dict[str, Schedule] = {
    # the network, observations and sample-prediction are the `reduced` preset's (irdp_model/presets/reduced.yaml),
    # so that the variants (eps, vpred, ...) layer on them; --set overrides would win over a variant
    "reduced": Schedule(
        episodes=40,
        image_size="96x96",
        preset="reduced",
        max_steps=2000,
        batch_size=16,
        trials=40,
        teacher_errors=TEACHER_ERRORS,
    ),
    "full": Schedule(
        episodes=40,
        image_size="128x128",
        preset="default",
        max_steps=None,
        batch_size=None,
        trials=20,
        teacher_errors=TEACHER_ERRORS,
    ),
}


def methods_for(task: str, only: list[str] | None = None) -> list[str]:
    """The methods the tables need for `task`, in table order (optionally restricted to `only`)."""
    out: list[str] = []
    for table in TABLES:
        if task in table.tasks:
            out += [m for _, m in table.rows if m is not None and m not in out]
    return [m for m in out if only is None or m in only]


OURS = "implicitrdp"  # every table compares its other rows against this method's cell


ATTENTION_METHODS = (
    ("implicitrdp", "virtual target (ours)", "tab:green"),
    ("aux_force", "force prediction", "tab:purple"),
    ("aux_none", "no auxiliary task", "tab:gray"),
)


def _cell(results: dict[str, dict[str, Any]], task: str, method: str | None) -> str:
    """'n/N (force-limit failures / time-outs)'; on every row but ImplicitRDP's also the Fisher p against it
    (a row that trains Ours' very configuration shows Ours' cell, marked)."""
    if method is None:
        return NOT_YET_RUN
    res = results.get(task, {}).get(method)
    if res is None:
        return "—"
    cell = f"{res['n_success']}/{res['n_trials']}"
    if "n_failure_force" in res:
        cell += f" ({res['n_failure_force']} / {res.get('n_timeout', 0)})"
    if res.get("same_configuration_as") == OURS:  # Table IV's row of the schedule's own parameterisation
        return cell + ", Ours' run (the same configuration)"
    ours = results.get(task, {}).get(OURS)
    if method != OURS and ours is not None:
        p = fisher_p(res["n_success"], res["n_trials"], ours["n_success"], ours["n_trials"])
        cell += f", p {p:.2g}"
    return cell


SET_SIZE = 20  # the paper's trials per cell: the counts per set of this many seeds


def successes_per_set(res: dict[str, Any]) -> list[int]:
    """Successes in each consecutive set of SET_SIZE seeds of an evaluation's trials; a summary read
    back from results.json carries them as `successes_per_20`."""
    if "successes_per_20" in res:
        return list(res["successes_per_20"])
    ok = [bool(t["success"]) for t in sorted(res.get("trials", []), key=lambda t: t["seed"])]
    return [sum(ok[i : i + SET_SIZE]) for i in range(0, len(ok) - SET_SIZE + 1, SET_SIZE)]


def render_tables(results: dict[str, dict[str, Any]]) -> str:
    """Markdown of Tables I-IV; `results[task][method]` holds evaluation summaries (n_success, n_trials).

    A cell: successes/trials, in brackets the force-limit failures / time-outs, and on every row but
    ImplicitRDP's the two-sided Fisher exact p of its comparison with ImplicitRDP's cell. Under Table I,
    ImplicitRDP's successes per set of 20 seeds.
    """
    lines: list[str] = []
    for t in TABLES:
        lines += [f"### Table {t.key}: {t.caption}", ""]
        lines.append("| Method | " + " | ".join(TASK_TITLES[x] for x in t.tasks) + " |")
        lines.append("| --- |" + " --- |" * len(t.tasks))
        for label, method in t.rows:
            lines.append(f"| {label} | " + " | ".join(_cell(results, task, method) for task in t.tasks) + " |")
        lines += [
            "",
            "Paper (real robot, 20 trials): " + "; ".join(f"{k} " + " / ".join(v) for k, v in t.paper.items()),
            "",
        ]
        if t.key == "I":
            sets = {x: successes_per_set(results[x][OURS]) for x in t.tasks if OURS in results.get(x, {})}
            per_task = [f"{TASK_TITLES[x]} " + " + ".join(f"{n}/{SET_SIZE}" for n in v) for x, v in sets.items() if v]
            if per_task:
                lines += [f"ImplicitRDP (Ours) per set of {SET_SIZE} seeds, in seed order: " + "; ".join(per_task), ""]
    return "\n".join(lines)
