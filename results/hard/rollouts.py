"""What hard-variant rollouts do, per seed (results/hard/README.md).

    MUJOCO_GL=egl python results/hard/rollouts.py switch_toggle|hole_insert CHECKPOINT [--latency-ms SLOW] SEED...

Runs irdp-eval's trial loop as the reproduction's evaluation runs it (results/diagnostics/replay.py:
96x96, JPEG 90, h_e = 6, l = 1, one thread) on the task's hard variant and prints one row per seed:
- switch_toggle: success or reason, the detent threshold [N] (hidden from the policy), the trial's
  largest contact force [N], whether the detent gave, the share of control steps in contact; and,
  where the detent gave, the force it took (the snap [N]), how fast the press force rose over the
  0.5 s before it [N/s], how far the force went past the snap afterwards [N] (the hard switch
  breaks beyond +2 N), and how many of the next 6 commands used no wrench read after the snap
  (what a policy executes without having felt it: none where a fast loop reads every wrench);
- hole_insert: success or reason, the TCP's horizontal distance [mm] from the bore centre at the
  first touch (0.5 N) and at the end, from the drawn (seen) hole centre at the end, the share of
  control steps in contact and the median contact force there [N], and over those steps the
  median depth of the command below the fingertip [mm] and its sideways speed [mm/s]. The bore is 10.4 mm wide and
  sits 3-5.5 mm from where the plate is drawn.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "diagnostics"))
from replay import TOUCH_N, first_touch_xy, replay_setup  # noqa: E402

from pipelines.evaluate import run_trial  # noqa: E402
from pipelines.evaluation.latency import NO_LATENCY, parse_latency  # noqa: E402
from pipelines.sim.env import CONTROL_PERIOD_S  # noqa: E402


def snap_columns(env, trial, runner) -> str:
    """Snap force, press rate before it, force past it afterwards and stale commands after it ('' if it never gave)."""
    snap_n = env.task.snap_force_n
    force_n = trial.true_force_n  # per control period: its largest noise-free contact force
    at = int(np.flatnonzero(force_n >= snap_n - 1e-9)[0])  # the period in which the detent gave
    rate_n_s = (force_n[at] - force_n[max(at - 5, 0)]) / (CONTROL_PERIOD_S * min(at, 5))
    past_n = max(float(force_n[at + 1 :].max(initial=0.0)) - snap_n, 0.0)
    # the newest wrench a command used: its chunk's first when run open loop, its own step's otherwise
    used = [start for start, _ in trial.command_chunk] if runner.loop == "receding" else range(trial.steps)
    stale = sum(u <= at for u in used[at + 1 : at + 7])
    return f"   {snap_n:5.1f}   {rate_n_s:5.1f}   {past_n:5.2f}   {stale}"


def switch_row(env, trial, runner) -> str:
    gave = "yes" if env.task.triggered else "no "
    contact = (trial.true_force_n > TOUCH_N).mean()
    row = f"{trial.reason[:38]:38s}  {env.params['threshold_n']:5.1f}   {trial.max_force_n:5.1f}   {gave:3s}   {contact:4.2f}"
    return row + (snap_columns(env, trial, runner) if env.task.triggered else "")


def hole_row(env, trial, runner) -> str:
    p = env.params
    bore = np.array([p["hole_x_m"], p["hole_y_m"]])
    seen = bore - p["bore_offset_m"] * np.array([np.cos(p["bore_offset_dir_rad"]), np.sin(p["bore_offset_dir_rad"])])
    first, end = first_touch_xy(trial), trial.tcp_pos_m[-1, :2]
    touching = trial.true_force_n > TOUCH_N
    first_mm = np.nan if first is None else 1e3 * np.linalg.norm(first - bore)
    force = np.median(trial.true_force_n[touching]) if touching.any() else 0.0
    below_mm = 1e3 * (trial.tcp_pos_m[:, 2] - trial.command_pos_m[:, 2])[touching]
    step_mm = 1e3 * np.linalg.norm(np.diff(trial.command_pos_m[:, :2], axis=0), axis=1)
    sideways_mm_s = step_mm[touching[1:]] / CONTROL_PERIOD_S
    return (
        f"{trial.reason[:24]:24s}  {first_mm:6.1f}     {1e3 * np.linalg.norm(end - bore):5.1f}  "
        f"{1e3 * np.linalg.norm(end - seen):5.1f}       {touching.mean():4.2f}     {force:4.1f}"
        f"     {np.median(below_mm) if below_mm.size else np.nan:5.2f}  {np.median(sideways_mm_s) if sideways_mm_s.size else np.nan:5.1f}"
    )


HEADERS = {
    "switch_toggle": "outcome                                 detent  peak F  gave  contact   snap  rate   past  stale",
    "hole_insert": "outcome                   first touch  end   end (seen)  contact  median F  below  sideways",
}
ROWS = {"switch_toggle": switch_row, "hole_insert": hole_row}

task, checkpoint, args = sys.argv[1], sys.argv[2], sys.argv[3:]
latency = NO_LATENCY
if args[:1] == ["--latency-ms"]:
    latency, args = parse_latency(args[1]), args[2:]
env, runner, adapter = replay_setup(checkpoint, task, "hard")
print("seed      " + HEADERS[task])
for seed in (int(s) for s in args):
    trial = run_trial(env, runner, adapter, seed, latency=latency)
    print(f"{seed}  {ROWS[task](env, trial, runner)}")
