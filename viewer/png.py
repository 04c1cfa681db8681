"""A static PNG of one episode's force and virtual-target plots, for people without a viewer.

Left column, over time: world force and |f| with the f_min / f_max thresholds, k_adp (log
scale), the TCP-to-target distance. Right column: TCP and virtual-target positions over time,
and the two paths seen from above (x-y) and from the side (x-z), the target coloured by k_adp.
Uses matplotlib's object API with the Agg canvas (no pyplot state, no display).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.compliance import StiffnessParams

__all__ = ["render_episode_png"]

_AXIS_COLORS = ("tab:red", "tab:green", "tab:blue")


def render_episode_png(
    episode: Mapping[str, np.ndarray],
    path: str | Path,
    params: StiffnessParams = StiffnessParams(),
    title: str = "",
    dpi: int = 110,
) -> Path:
    """Write the PNG of one episode (a `Dataset.episode(i)` dict) and return its path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    ts = np.asarray(episode["timestamp"], np.float64)
    t_s = ts - ts[0]
    pos = np.asarray(episode["tcp_pos"], np.float64)
    target = np.asarray(episode["virtual_target"], np.float64)
    force = np.asarray(episode["wrench_world"], np.float64)[:, :3]
    k = np.asarray(episode["stiffness"], np.float64)

    fig = Figure(figsize=(14, 9), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(3, 2)
    ax_f, ax_k, ax_d = (fig.add_subplot(grid[i, 0]) for i in range(3))
    ax_p, ax_xy, ax_xz = fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, 1]), fig.add_subplot(grid[2, 1])
    _plot_force(ax_f, t_s, force, params)
    _plot_stiffness(ax_k, t_s, k, params)
    ax_d.plot(t_s, 1000.0 * np.linalg.norm(target - pos, axis=1), color="tab:cyan", lw=1.4, label="|x_vt - x_tcp|")
    ax_d.set(title="TCP to virtual target", ylabel="distance [mm]", xlabel="time since episode start [s]")
    _plot_positions(ax_p, t_s, pos, target)
    scatter = _plot_views(ax_xy, ax_xz, pos, target, k, LogNorm(vmin=params.k_min_n_per_m, vmax=params.k_max_n_per_m))
    fig.colorbar(scatter, ax=[ax_xy, ax_xz], label="k_adp [N/m] (target colour)")

    for ax in (ax_f, ax_k, ax_d, ax_p, ax_xy, ax_xz):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="best", ncols=2 if ax is ax_p else 1)
    fig.suptitle(title or "episode", fontsize=12)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


def _plot_force(ax: Any, t_s: np.ndarray, force: np.ndarray, params: StiffnessParams) -> None:
    for i, axis in enumerate("xyz"):
        ax.plot(t_s, force[:, i], color=_AXIS_COLORS[i], lw=1, label=f"F{axis}")
    ax.plot(t_s, np.linalg.norm(force, axis=1), color="black", lw=1.6, label="|f|")
    ax.axhline(params.f_min_n, color="tab:green", ls="--", lw=1, label=f"f_min {params.f_min_n:g} N")
    ax.axhline(params.f_max_n, color="tab:red", ls="--", lw=1, label=f"f_max {params.f_max_n:g} N")
    ax.set(title="force, world frame", ylabel="force [N]")


def _plot_stiffness(ax: Any, t_s: np.ndarray, k: np.ndarray, params: StiffnessParams) -> None:
    ax.semilogy(t_s, k, color="tab:purple", lw=1.4, label="k_adp")
    ax.axhline(params.k_min_n_per_m, color="gray", ls=":", lw=1, label=f"k_min {params.k_min_n_per_m:g}")
    ax.axhline(params.k_max_n_per_m, color="gray", ls="--", lw=1, label=f"k_max {params.k_max_n_per_m:g}")
    ax.set(title="adaptive stiffness", ylabel="k_adp [N/m]")


def _plot_positions(ax: Any, t_s: np.ndarray, pos: np.ndarray, target: np.ndarray) -> None:
    for i, axis in enumerate("xyz"):
        ax.plot(t_s, pos[:, i], color=_AXIS_COLORS[i], lw=1.4, label=f"tcp {axis}")
        ax.plot(t_s, target[:, i], color=_AXIS_COLORS[i], lw=1, ls="--", label=f"target {axis}")
    ax.set(
        title="TCP (solid) and virtual target (dashed)", ylabel="position [m]", xlabel="time since episode start [s]"
    )


def _plot_views(ax_xy: Any, ax_xz: Any, pos: np.ndarray, target: np.ndarray, k: np.ndarray, norm: Any) -> Any:
    """Top and side views of the TCP path and the virtual targets coloured by k_adp; the last scatter."""
    for ax, (a, b), label in ((ax_xy, (0, 1), "top view"), (ax_xz, (0, 2), "side view")):
        ax.plot(pos[:, a], pos[:, b], color="0.25", lw=1.0, label="tcp path", zorder=3)
        ax.plot(pos[0, a], pos[0, b], "o", color="0.25", ms=5, label="start", zorder=4)
        kc = np.clip(k, norm.vmin, norm.vmax)
        scatter = ax.scatter(target[:, a], target[:, b], c=kc, cmap="plasma_r", norm=norm, s=9, label="virtual target")
        ax.set(title=label, xlabel=f"{'xyz'[a]} [m]", ylabel=f"{'xyz'[b]} [m]", aspect="equal")
        ax.set_aspect("equal", adjustable="datalim")
    return scatter
