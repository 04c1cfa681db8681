"""What hard-variant rollouts do, per seed (results/hard/README.md).

    MUJOCO_GL=egl python results/hard/rollouts.py switch_toggle|hole_insert CHECKPOINT SEED...

Runs irdp-eval's trial loop as the reproduction's evaluation runs it (results/diagnostics/replay.py:
96x96, JPEG 90, h_e = 6, l = 1, one thread) on the task's hard variant and prints one row per seed:
- switch_toggle: success or reason, the detent threshold [N] (hidden from the policy), the trial's
  largest contact force [N], whether the detent gave, the share of control steps in contact;
- hole_insert: success or reason, the TCP's horizontal distance [mm] from the bore centre at the
  first touch (0.5 N) and at the end, from the drawn (seen) hole centre at the end, the share of
  control steps in contact and the median contact force there [N]. The bore is 10.4 mm wide and
  sits 3-5.5 mm from where the plate is drawn.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "diagnostics"))
from replay import TOUCH_N, first_touch_xy, replay_setup  # noqa: E402

from pipelines.evaluate import run_trial  # noqa: E402
from pipelines.sim.env import make_env  # noqa: E402


def switch_row(env, trial) -> str:
    gave = "yes" if env.task.triggered else "no "
    contact = (trial.true_force_n > TOUCH_N).mean()
    return f"{trial.reason[:38]:38s}  {env.params['threshold_n']:5.1f}   {trial.max_force_n:5.1f}   {gave:3s}   {contact:4.2f}"


def hole_row(env, trial) -> str:
    p = env.params
    bore = np.array([p["hole_x_m"], p["hole_y_m"]])
    seen = bore - p["bore_offset_m"] * np.array([np.cos(p["bore_offset_dir_rad"]), np.sin(p["bore_offset_dir_rad"])])
    first, end = first_touch_xy(trial), trial.tcp_pos_m[-1, :2]
    touching = trial.true_force_n > TOUCH_N
    first_mm = np.nan if first is None else 1e3 * np.linalg.norm(first - bore)
    force = np.median(trial.true_force_n[touching]) if touching.any() else 0.0
    return (
        f"{trial.reason[:24]:24s}  {first_mm:6.1f}     {1e3 * np.linalg.norm(end - bore):5.1f}  "
        f"{1e3 * np.linalg.norm(end - seen):5.1f}       {touching.mean():4.2f}     {force:4.1f}"
    )


HEADERS = {
    "switch_toggle": "outcome                                 detent  peak F  gave  contact",
    "hole_insert": "outcome                   first touch  end   end (seen)  contact  median F",
}
ROWS = {"switch_toggle": switch_row, "hole_insert": hole_row}

task, checkpoint = sys.argv[1], sys.argv[2]
_, runner, adapter = replay_setup(checkpoint, task)
env = make_env(task, seed=0, image_size=(96, 96), variant="hard")
print("seed      " + HEADERS[task])
for seed in (int(s) for s in sys.argv[3:]):
    trial = run_trial(env, runner, adapter, seed)
    print(f"{seed}  {ROWS[task](env, trial)}")
