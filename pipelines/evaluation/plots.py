"""Figures of an evaluation (matplotlib object API on the Agg canvas: no display, no global state)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pipelines.evaluation.trial import Trial

__all__ = ["figure", "plot_wrench", "image_strip", "smooth", "plot_attention"]


def figure(w_in: float, h_in: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in))
    FigureCanvasAgg(fig)
    return fig


def plot_wrench(trial: Trial, limit_n: float | None, path: Path, title: str) -> Path:
    """|F| of every sensor sample, the noise-free maximum per period, the 10 Hz world force, the limit."""
    fig = figure(7.5, 4.2)
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    ax1.plot(trial.force_500hz_t_s, trial.force_500hz_n, lw=0.6, color="0.55", label="|F| sensor (500 Hz)")
    ax1.step(
        trial.t_s + 0.1,
        trial.true_force_n,
        where="pre",
        lw=1.2,
        color="tab:purple",
        label="max |F| per step (noise-free)",
    )
    if limit_n is not None:
        ax1.axhline(limit_n, color="tab:red", ls="--", lw=1.0, label=f"failure limit {limit_n:g} N")
    ax1.set_ylabel("force [N]")
    ax1.legend(fontsize=7, loc="upper left")
    for j, (name, color) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:blue"))):
        ax2.plot(trial.t_s, trial.force_world[:, j], color=color, lw=1.0, label=f"F{name} world (policy input, 10 Hz)")
    for t, r in zip(trial.t_s, trial.refreshed):
        if r:
            ax2.axvline(t, color="0.85", lw=0.6, zorder=0)
    ax2.set_xlabel("time [s] (grey lines: slow-loop refresh)")
    ax2.set_ylabel("force [N]")
    ax2.legend(fontsize=7, loc="upper left")
    outcome = "success" if trial.success else "failure"
    fig.suptitle(f"{title} seed {trial.seed}: {outcome} ({trial.reason})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def image_strip(trials: list[Trial], path: Path, n_frames: int = 8) -> Path:
    """One row per selected rollout: n_frames camera frames evenly spread over the rollout."""
    import cv2

    rows = []
    for tr in trials:
        idx = np.linspace(0, len(tr.frames) - 1, n_frames).round().astype(int)
        row = np.concatenate([tr.frames[i] for i in idx], axis=1)
        band = np.empty((14, row.shape[1], 3), np.uint8)
        band[:] = (150, 230, 150) if tr.success else (235, 130, 130)  # green: success, red: failure
        rows.append(np.concatenate([band, row], axis=0))
        cv2.putText(
            rows[-1],
            f"seed {tr.seed} {'success' if tr.success else 'failure'}: {tr.reason}"[:80],
            (3, 11),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.35,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    width = max(r.shape[1] for r in rows)
    img = np.concatenate([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows], axis=0)
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return path


def smooth(values: np.ndarray, window: int = 10) -> np.ndarray:
    """Centred sliding mean (the paper smooths its attention curves with a window of 10), averaged over
    what exists (at the edges, and where a value is NaN: no target computed at that step)."""
    values = np.asarray(values, np.float64)
    have = np.isfinite(values)
    kernel = np.ones(max(1, min(window, len(values))))
    with np.errstate(invalid="ignore", divide="ignore"):
        total = np.convolve(np.where(have, values, 0.0), kernel, mode="same")
        return total / np.convolve(have.astype(np.float64), kernel, mode="same")


def plot_attention(trial: Trial, path: Path, title: str, window: int = 10) -> Path:
    """Paper Fig. attention: first-layer attention summed over visual and over force tokens, smoothed."""
    vis = np.array([a.visual for a in trial.attention])
    frc = np.array([a.force for a in trial.attention])
    fig = figure(6.5, 3.0)
    ax = fig.subplots()
    t = trial.t_s[: len(vis)]
    for values, name, color in ((vis, "visual tokens", "tab:blue"), (frc, "force tokens", "tab:orange")):
        ax.plot(t, values, color=color, lw=0.6, alpha=0.35)
        ax.plot(t, smooth(values, window), color=color, lw=1.6, label=f"{name} (window {window})")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("summed attention weight")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    ax.set_title(f"{title}: first-layer cross-attention, mean over heads, queries, DDIM steps", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
