"""How a box_flip policy fails: the box's tilt, the contact force and where the command is, per trial.

    MUJOCO_GL=egl python results/diagnostics/box_flip_failures.py [--variant hard] CHECKPOINT 900000 900001 ...

Runs irdp-eval's trial loop (`pipelines.evaluate.run_trial`; 96x96 camera and images, JPEG 90,
h_e = 6, l = 1) with the environment's step wrapped to log, per control step, the box's tilt, the
noise-free contact force (world x and z) and the commanded TCP position relative to the box's
hinge edge (the back face is at x = -100 mm, the top at z = 30 mm). Prints per seed: outcome,
first contact, the largest tilt, the tilt and force when the force first passed 11 N, and at the
end; the jumps (a commanded step of more than 6 mm in one 0.1 s control period while touching the
box, > 1 N, at a tilt below 15 deg; the teacher moves at most ~3 mm per period there) with the
fast step i of the chunk they came from; then one class per failure, the count of each class and
of trials with a jump per outcome:

  top press        force limit, box flat (tilt < 2 deg), force mostly along world z
  hard push        force limit while the box tilts 2-45 deg, force mostly along -x (the back face)
  pressed down     force limit on the pivoting box, force mostly along z
  lost the face    time-out after the box tilted >= 3 deg: it fell back while the fingertip moved on
  over the top     time-out, the box never tilted 3 deg, the command ended past the back face (x > -80 mm)
  never pushed     time-out, the box never tilted 3 deg, the command stayed behind the back face
"""

import collections
import sys

import numpy as np
from replay import replay_setup

from pipelines.evaluate import run_trial

T, TILT, FORCE, FX, FZ, X, Z, Y = range(8)  # columns of the log
JUMP_MM, JUMP_MAX_TILT_DEG, TOUCH_N = 6.0, 15.0, 1.0


def failure_class(a: np.ndarray, force_failure: bool) -> str:
    """One of the classes of the module docstring, from a trial's log (rows of the columns above)."""
    if force_failure:
        last = a[-1]
        if last[TILT] < 2.0:
            return "top press" if abs(last[FZ]) > abs(last[FX]) else "hard push"
        if last[TILT] <= 45.0 and abs(last[FX]) >= abs(last[FZ]):
            return "hard push"
        return "pressed down"
    if a[:, TILT].max() >= 3.0:
        return "lost the face"
    return "over the top" if a[-1, X] > -80.0 else "never pushed"


def jumps(a: np.ndarray, fast_step: list[int]) -> list[tuple[float, float, int]]:
    """(time s, step mm, fast step i) of every jump (see the module docstring) in a trial's log."""
    step_mm = np.linalg.norm(np.diff(a[:, [X, Y, Z]], axis=0), axis=1)
    hit = (step_mm > JUMP_MM) & (a[1:, FORCE] > TOUCH_N) & (a[:-1, TILT] < JUMP_MAX_TILT_DEG)
    return [(a[k + 1, T], step_mm[k], fast_step[k + 1]) for k in np.flatnonzero(hit)]


args = sys.argv[1:]
variant = "nominal"
if args[:1] == ["--variant"]:
    variant, args = args[1], args[2:]
env, runner, adapter = replay_setup(args[0], "box_flip", variant)
log: list[tuple[float, ...]] = []
env_step = env.step


def logged_step(pos, quat):
    res = env_step(pos, quat)
    w = env.true_wrench_world()
    hinge, _ = env.task.box_pose(env)
    rel_mm = 1000.0 * (np.asarray(pos) - hinge)
    tilt_deg = np.rad2deg(env.task.tilt_rad(env))
    log.append((env.t_ns / 1e9, tilt_deg, res.max_force_n, w[0], w[2], rel_mm[0], rel_mm[2], rel_mm[1]))
    return res


fast_steps: list[int] = []  # per control step: the chunk's fast step i that produced the target
runner_act = runner.act


def logged_act(obs):
    target = runner_act(obs)
    fast_steps.append(target.fast_step)
    return target


env.step, runner.act = logged_step, logged_act
classes: collections.Counter[str] = collections.Counter()
with_jump: collections.Counter[str] = collections.Counter()
for seed in (int(s) for s in args[1:]):
    log.clear()
    fast_steps.clear()
    trial = run_trial(env, runner, adapter, seed)
    a = np.array(log)
    touch = a[a[:, FORCE] > 0.5, T]
    high = a[a[:, FORCE] > 11.0]
    first = (
        f"first > 11 N at {high[0, T]:.1f} s: tilt {high[0, TILT]:.0f} deg, Fx {high[0, FX]:.1f} Fz {high[0, FZ]:.1f} N"
        if len(high)
        else ""
    )
    kind = "" if trial.success else failure_class(a, "force" in trial.reason)
    classes[kind or "success"] += 1
    jumped = jumps(a, fast_steps)
    with_jump[kind or "success"] += bool(jumped)
    print(
        seed,
        "success" if trial.success else f"FAIL ({kind})",
        f"| touch {touch[0] if len(touch) else -1:.1f} s, end {a[-1, T]:.1f} s,"
        f" max tilt {a[:, TILT].max():.0f} deg | {first} | end: tilt {a[-1, TILT]:.0f} deg,"
        f" Fx {a[-1, FX]:.1f} Fz {a[-1, FZ]:.1f} N, command x {a[-1, X]:.0f} z {a[-1, Z]:.0f} mm",
        "| jumps (s, mm, i):",
        " ".join(f"{t:.1f}/{mm:.0f}/{i}" for t, mm, i in jumped) or "none",
    )
print("classes:", ", ".join(f"{k} {n} ({with_jump[k]} with a jump)" for k, n in classes.most_common()))
