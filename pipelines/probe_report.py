"""irdp-probe's outputs: the summary numbers, the table on stdout, probe.json and probe.png."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["summarize", "table", "write_outputs", "teacher_response"]

MM = 1e3


def teacher_response(force_n: np.ndarray, next_disp_m: np.ndarray) -> float:
    """Least-squares slope [m/N] of the teacher's next displacement along n against |F| (with an intercept)."""
    if len(force_n) < 2 or np.ptp(force_n) == 0:
        return float("nan")
    return float(np.polyfit(force_n, next_disp_m, 1)[0])


def _stats_mm(values: np.ndarray | None) -> dict[str, float] | None:
    if values is None or len(values) == 0:
        return None
    v = MM * np.asarray(values, np.float64)
    return {
        "mean": float(v.mean()),
        "median": float(np.median(v)),
        "p10": float(np.percentile(v, 10)),
        "p90": float(np.percentile(v, 90)),
        "n": int(len(v)),
    }


def _finite(value: float) -> float | None:
    """None for a slope that does not exist (JSON has no NaN)."""
    return float(value) if np.isfinite(value) else None


def _share(values: np.ndarray | None) -> float | None:
    return float(np.mean(values)) if values is not None and len(values) else None


def summarize(pooled: dict[str, np.ndarray | None], meta: dict[str, Any]) -> dict[str, Any]:
    """probe.json: the numbers in mm, mm/N and attention shares, with the per-window values for the figure."""

    force, teacher_next = pooled["force_n"], pooled["teacher_next_m"]
    return {
        **meta,
        "contact_steps": int(len(force)),
        "force_response_mm_per_n": _stats_mm(pooled["response_m_per_n"]),
        "compliance_mm_per_n": _stats_mm(pooled["compliance_m_per_n"]),
        "teacher_response_mm_per_n": _finite(MM * teacher_response(force, teacher_next)),
        "zeroed_wrench_shift_along_n_mm": _stats_mm(pooled["zeroed_along_n_m"]),
        "zeroed_wrench_shift_norm_mm": _stats_mm(pooled["zeroed_norm_m"]),
        "attention_force_share": {
            "contact": _share(pooled["attention_contact"]),
            "free": _share(pooled["attention_free"]),
        },
        "per_window": {
            "response_mm_per_n": (MM * pooled["response_m_per_n"]).round(5).tolist(),
            "force_n": force.round(4).tolist(),
            "teacher_next_mm": (MM * teacher_next).round(5).tolist(),
        },
    }


def _fmt(stats: dict[str, float | None] | None, key: str = "mean") -> str:
    return "n/a" if stats is None or stats[key] is None else f"{stats[key]:+.3f}"


def table(r: dict[str, Any]) -> str:
    """The probe's numbers as a markdown table (positive along n: backing off, with the force)."""
    resp, comp = r["force_response_mm_per_n"], r["compliance_mm_per_n"]
    att = r["attention_force_share"]
    share = (
        "n/a (no attention layers)"
        if att["contact"] is None
        else f"{att['contact']:.3f} (free space {att['free']:.3f})"
    )
    rows = [
        (
            "policy: next target along n per N added [mm/N]",
            f"{_fmt(resp)} (median {_fmt(resp, 'median')}, p10 {_fmt(resp, 'p10')}, p90 {_fmt(resp, 'p90')}, {resp['n'] if resp else 0} windows)",
        ),
        ("dataset compliance 1/k_adp [mm/N]", f"{_fmt(comp)} (median {_fmt(comp, 'median')})"),
        ("teacher: next displacement along n vs |F| [mm/N]", _fmt({"mean": r["teacher_response_mm_per_n"]})),
        ("wrench zeroed: next target shift along n [mm]", _fmt(r["zeroed_wrench_shift_along_n_mm"])),
        ("wrench zeroed: next target shift, length [mm]", _fmt(r["zeroed_wrench_shift_norm_mm"])),
        ("first-layer attention on force tokens at contact", share),
    ]
    head = [
        f"# Force-response probe: {r['variant']} ({r['loop']}) on {r['data']}",
        "",
        f"{r['contact_steps']} contact steps (|F| > {r['f_min_n']:g} N) in episodes {r['episodes']}, +{r['delta_n']:g} N along n",
        "",
        "| Quantity | Value |",
        "| --- | --- |",
    ]
    return "\n".join(head + [f"| {k} | {v} |" for k, v in rows])


def _plot(r: dict[str, Any], path: Path) -> Path:
    from pipelines.evaluation.plots import figure

    fig = figure(9.0, 3.2)
    ax1, ax2 = fig.subplots(1, 2)
    w = r["per_window"]
    if w["response_mm_per_n"]:
        ax1.hist(w["response_mm_per_n"], bins=30, color="tab:blue", alpha=0.7, label="policy (per window)")
    if r["compliance_mm_per_n"]:
        ax1.axvline(r["compliance_mm_per_n"]["mean"], color="tab:green", ls="--", label="compliance 1/k_adp (mean)")
    if r["teacher_response_mm_per_n"] is not None:
        ax1.axvline(r["teacher_response_mm_per_n"], color="tab:red", ls=":", label="teacher slope")
    ax1.set_xlabel("next target along n per N [mm/N] (+: backing off)")
    ax1.set_ylabel("windows")
    ax1.legend(fontsize=7)
    ax2.scatter(w["force_n"], w["teacher_next_mm"], s=4, color="0.4", label="teacher next displacement")
    if r["teacher_response_mm_per_n"] is not None and w["force_n"]:
        f = np.array([min(w["force_n"]), max(w["force_n"])])
        b = float(np.mean(w["teacher_next_mm"]) - r["teacher_response_mm_per_n"] * np.mean(w["force_n"]))
        ax2.plot(f, b + r["teacher_response_mm_per_n"] * f, color="tab:red", ls=":", label="least-squares slope")
    ax2.set_xlabel("|F| [N]")
    ax2.set_ylabel("along n [mm]")
    ax2.legend(fontsize=7)
    fig.suptitle(f"force-response probe: {r['variant']} on {Path(r['data']).name}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def write_outputs(r: dict[str, Any], out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    (out / "probe.json").write_text(json.dumps(r, indent=1))
    return [out / "probe.json", _plot(r, out / "probe.png")]
