"""The viewer layouts, built in one place: camera and 3D on the left, plots on the right.

`dataset_blueprint` for one dataset episode, `recording_blueprint` for a raw recording (one
camera view per image topic, one plot per stream). Views carry names with units; the time panel
opens on recording time.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from viewer import entities as ent

__all__ = ["dataset_blueprint", "recording_blueprint"]


def _plot(origin: str, name: str) -> Any:
    import rerun.blueprint as rrb

    return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=rrb.PlotLegend(visible=True))


def _scene_3d(name: str) -> Any:
    import rerun.blueprint as rrb

    return rrb.Spatial3DView(origin=ent.WORLD, name=name)


def _finish(left: list[Any], right: Any) -> Any:
    import rerun.blueprint as rrb

    layout = rrb.Horizontal(rrb.Vertical(*left), right, column_shares=[2, 3]) if left else right
    return rrb.Blueprint(layout, rrb.TimePanel(timeline=ent.TIME), collapse_panels=True)


def dataset_blueprint(has_camera: bool) -> Any:
    """Camera over 3D scene; tabs of plots: compliance (|f|, k_adp, distance, world force) and wrench."""
    import rerun.blueprint as rrb

    left = []
    if has_camera:
        left.append(rrb.Spatial2DView(origin=f"{ent.CAMERA}/rgb", name="camera0_rgb"))
    left.append(_scene_3d("TCP, world force, virtual target, compliance"))
    compliance = rrb.Vertical(
        _plot(ent.FORCE_NORM, "|f| with f_min / f_max [N]"),
        _plot(ent.STIFFNESS, "adaptive stiffness k_adp [N/m]"),
        _plot(ent.TCP_TO_TARGET_DISTANCE, "TCP to virtual target [mm]"),
        _plot(ent.FORCE_WORLD, "force, world frame [N]"),
        name="compliance",
    )
    wrench = rrb.Grid(
        _plot(ent.FORCE_TCP, "force, TCP frame [N]"),
        _plot(ent.TORQUE_TCP, "torque, TCP frame [N m]"),
        _plot(ent.FORCE_WORLD, "force, world frame [N]"),
        _plot(ent.TORQUE_WORLD, "torque, world frame [N m]"),
        name="wrench",
    )
    return _finish(left, rrb.Tabs(compliance, wrench, active_tab=0))


def recording_blueprint(
    camera_entities: Sequence[str], tabs: Sequence[tuple[str, Sequence[tuple[str, str]]]], has_poses: bool
) -> Any:
    """Cameras and the 3D poses left; right, one tab of plots per topic (entity, title) above the gap log."""
    import rerun.blueprint as rrb

    left = [rrb.Spatial2DView(origin=path, name=path.removeprefix(f"{ent.CAMERA}/")) for path in camera_entities]
    if has_poses:
        left.append(_scene_3d("poses"))
    topic_tabs = [rrb.Vertical(*[_plot(origin, title) for origin, title in plots], name=name) for name, plots in tabs]
    right = rrb.Vertical(
        rrb.Tabs(*topic_tabs) if topic_tabs else rrb.TextLogView(origin=ent.EVENTS, name="no decodable topics"),
        rrb.TextLogView(origin=ent.EVENTS, name="gaps and repeated stamps"),
        row_shares=[4, 1],
    )
    return _finish(left, right)
