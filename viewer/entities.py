"""Entity paths and timeline names: the one place the logger, the blueprint and the tests agree on.

Units are in the names (`_n`, `_nm`, `_n_per_m`, `_mm`) so a reader of the viewer's entity tree
knows what a number means without opening the docs.
"""

from __future__ import annotations

__all__ = [
    "TIME",
    "STEP",
    "WORLD",
    "CAMERA",
    "TCP",
    "TCP_PATH",
    "FORCE_ARROW",
    "VIRTUAL_TARGET",
    "TCP_TO_TARGET",
    "STIFFNESS_ELLIPSOID",
    "PLOTS",
    "FORCE_TCP",
    "TORQUE_TCP",
    "FORCE_WORLD",
    "TORQUE_WORLD",
    "FORCE_NORM",
    "FORCE_NORM_SERIES",
    "F_MIN",
    "F_MAX",
    "STIFFNESS",
    "TCP_TO_TARGET_DISTANCE",
    "ACTION_CHUNK_TCP",
    "ACTION_CHUNK_TARGET",
    "RAW",
    "EVENTS",
    "raw_stream_path",
]

# Timelines. TIME is recording time (header stamps for datasets, log times for raw recordings);
# STEP is the 10 Hz grid index of a dataset episode.
TIME = "time"
STEP = "step"

WORLD = "world"
CAMERA = "camera"  # datasets: camera/rgb; raw recordings: camera/<topic>
TCP = "world/tcp"  # Transform3D + axes: the TCP frame
TCP_PATH = "world/tcp_path"  # static polyline of the whole episode
FORCE_ARROW = "world/force_world"  # arrow at the TCP, length = force * scale
VIRTUAL_TARGET = "world/virtual_target"  # point, coloured by stiffness
TCP_TO_TARGET = "world/tcp_to_target"  # line TCP -> virtual target, coloured by stiffness
STIFFNESS_ELLIPSOID = "world/tcp_compliance"  # ellipsoid with semi-axes ~ 1/k (long = soft)

PLOTS = "plots"
FORCE_TCP = "plots/force_tcp_n"
TORQUE_TCP = "plots/torque_tcp_nm"
FORCE_WORLD = "plots/force_world_n"
TORQUE_WORLD = "plots/torque_world_nm"
FORCE_NORM = "plots/force_norm_n"  # a group: the norm and its two thresholds
FORCE_NORM_SERIES = "plots/force_norm_n/norm"
F_MIN = "plots/force_norm_n/f_min"
F_MAX = "plots/force_norm_n/f_max"
STIFFNESS = "plots/stiffness_n_per_m"
TCP_TO_TARGET_DISTANCE = "plots/tcp_to_target_mm"
ACTION_CHUNK_TCP = "world/action_chunk/tcp"  # the loader's pose chunk at each step, back in world coordinates
ACTION_CHUNK_TARGET = "world/action_chunk/virtual_target"  # its virtual-target chunk, coloured by its k_adp

RAW = "streams"  # raw recordings: one subtree per topic
EVENTS = "events"  # gaps and repeated stamps, as text-log lines at the time they happen


def raw_stream_path(topic: str) -> str:
    """`/wrist/ft` -> `streams/wrist/ft`: the topic's own hierarchy, under one root."""
    return f"{RAW}/{topic.strip('/')}"
