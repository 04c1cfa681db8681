"""The MJCF shared by every task: table, light, the position-controlled tool and its wrist camera.

The tool is a mocap body `tcp` (the robot's TCP, moved kinematically: an infinitely stiff
position controller, like the paper's tuned PI loop) carrying
- the compliant fingertip `finger`: three slide joints (tool x, y, z) with a spring of
  `FINGER_STIFFNESS_N_PER_M` each, gravity-compensated, one capsule whose tip sphere centre is
  the TCP point when the spring is at rest;
- the wrist camera `wrist`, fixed to the TCP, looking along the tool axis at the fingertip.
Only the fingertip collides; the flange is drawn but passes through things.

Tool frame: +z points out of the tool towards the work; a tool pointing straight down has
quaternion (x,y,z,w) = (1, 0, 0, 0) in the world. The table top is the plane z = 0.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "PHYSICS_DT_S",
    "FINGER_STIFFNESS_N_PER_M",
    "FINGER_LATERAL_STIFFNESS_N_PER_M",
    "FINGER_DAMPING_NS_PER_M",
    "TIP_RADIUS_M",
    "TIP_LENGTH_M",
    "build_mjcf",
    "camera_matrix",
    "camera_xyaxes",
]

PHYSICS_DT_S = 0.002  # 500 Hz physics; the F/T sensor and pose are sampled at every step
FINGER_STIFFNESS_N_PER_M = 600.0  # along the tool axis: 8 N compresses the fingertip by ~13 mm
FINGER_LATERAL_STIFFNESS_N_PER_M = 1500.0  # sideways: stiffer, so a rim does not steer the tip in by itself
FINGER_DAMPING_NS_PER_M = 5.0  # ~0.7 of critical for the 20 g fingertip
FINGER_TRAVEL_M = 0.03  # joint range; beyond it the fingertip is stiff (the flange would hit)
TIP_RADIUS_M = 0.005
TIP_LENGTH_M = 0.045  # capsule segment from the tip sphere centre up the tool
CAMERA_POS_TCP_M = (0.065, 0.0, -0.075)  # on the tool +x side: above the tip when pitched
CAMERA_AIM_TCP_M = (0.0, 0.0, 0.03)  # a point just beyond the tip
CAMERA_FOVY_DEG = 70.0


def camera_xyaxes(pos: np.ndarray, aim: np.ndarray, up_hint: np.ndarray) -> np.ndarray:
    """MuJoCo camera `xyaxes` that make a camera at `pos` look at `aim` (cameras look along -z)."""
    look = np.asarray(aim, float) - np.asarray(pos, float)
    z_cam = -look / np.linalg.norm(look)
    x_cam = np.cross(up_hint, z_cam)
    x_cam /= np.linalg.norm(x_cam)
    y_cam = np.cross(z_cam, x_cam)
    return np.concatenate([x_cam, y_cam])


def camera_matrix(fovy_deg: float, size_wh: tuple[int, int]) -> np.ndarray:
    """The 3x3 intrinsics K [px] of a MuJoCo camera with vertical field of view `fovy_deg` rendering
    `size_wh` = (width, height) images, in the ROS/OpenCV convention (optical frame x right, y down,
    z forward; pixel centres at integer coordinates, so the image centre is ((w-1)/2, (h-1)/2)).

    MuJoCo renders a symmetric frustum whose height spans fovy, with square pixels:
    fy = (h/2) / tan(fovy/2) and fx = fy.
    """
    w, h = size_wh
    f_px = (h / 2.0) / np.tan(np.radians(fovy_deg) / 2.0)
    return np.array([[f_px, 0.0, (w - 1) / 2.0], [0.0, f_px, (h - 1) / 2.0], [0.0, 0.0, 1.0]])


def _fmt(v: object) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.ravel(v))


def _tool_xml(tcp_pos: np.ndarray, tcp_quat_xyzw: np.ndarray) -> str:
    q_wxyz = np.roll(np.asarray(tcp_quat_xyzw, float), 1)
    # "Up" in the image is the tool +x side, so the tip sits low in the frame.
    xy = camera_xyaxes(np.array(CAMERA_POS_TCP_M), np.array(CAMERA_AIM_TCP_M), np.array([1.0, 0.0, 0.0]))
    c, r, travel = FINGER_DAMPING_NS_PER_M, TIP_RADIUS_M, FINGER_TRAVEL_M
    k_lat, k_ax = FINGER_LATERAL_STIFFNESS_N_PER_M, FINGER_STIFFNESS_N_PER_M
    joints = "\n".join(
        f'      <joint name="finger_{ax}" type="slide" axis="{axis}" stiffness="{k}" damping="{c}" '
        f'range="{-travel} {travel}" armature="0.001"/>'
        for ax, axis, k in (("x", "1 0 0", k_lat), ("y", "0 1 0", k_lat), ("z", "0 0 1", k_ax))
    )
    return f"""
    <body name="tcp" mocap="true" pos="{_fmt(tcp_pos)}" quat="{_fmt(q_wxyz)}">
      <geom name="flange" type="cylinder" pos="0 0 -0.075" size="0.025 0.012" rgba="0.25 0.25 0.28 1"
            contype="0" conaffinity="0" mass="0"/>
      <geom name="sensor" type="cylinder" pos="0 0 -0.058" size="0.022 0.006" rgba="0.1 0.3 0.7 1"
            contype="0" conaffinity="0" mass="0"/>
      <camera name="wrist" pos="{_fmt(CAMERA_POS_TCP_M)}" xyaxes="{_fmt(xy)}" fovy="{CAMERA_FOVY_DEG}"/>
      <site name="tcp_site" size="0.002" rgba="1 0 0 0"/>
      <body name="finger" gravcomp="1">
{joints}
        <geom name="tip" type="capsule" fromto="0 0 0 0 0 {-TIP_LENGTH_M}" size="{r}" mass="0.02"
              rgba="0.95 0.6 0.1 1" friction="0.6 0.005 0.0001" priority="1"/>
      </body>
    </body>"""


def build_mjcf(
    task_bodies_xml: str,
    tcp_pos: np.ndarray,
    tcp_quat_xyzw: np.ndarray,
    image_size_wh: tuple[int, int],
    table_friction: float = 0.6,
    extra_xml: str = "",
) -> str:
    """A complete model: the shared scene plus the task's `<body>`s (and e.g. `<equality>` in `extra_xml`)."""
    w, h = image_size_wh
    return f"""<mujoco model="irdp_sim">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{PHYSICS_DT_S}" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <default>
    <!-- Stiff contacts: the default 20 ms time constant lets a 0.2 kg box sink millimetres into a wall. -->
    <geom solref="0.005 1" solimp="0.95 0.99 0.001"/>
  </default>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{max(w, 64)}" offheight="{max(h, 64)}"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.82 0.78" rgb2="0.72 0.72 0.68"
             width="64" height="64"/>
    <material name="table" texture="grid" texrepeat="12 12"/>
  </asset>
  <worldbody>
    <light pos="0.2 -0.3 1.0" dir="-0.2 0.3 -1" diffuse="0.5 0.5 0.5" castshadow="false"/>
    <geom name="table" type="box" pos="0 0 -0.02" size="0.4 0.4 0.02" material="table"
          friction="{table_friction} 0.005 0.0001"/>
{task_bodies_xml}
{_tool_xml(tcp_pos, tcp_quat_xyzw)}
  </worldbody>
{extra_xml}
</mujoco>"""
