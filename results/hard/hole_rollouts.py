"""What hard hole_insert rollouts do: where the fingertip touches and ends against the bore (results/hard/README.md).

    MUJOCO_GL=egl python results/hard/hole_rollouts.py CHECKPOINT SEED...

Runs irdp-eval's trial loop as the reproduction's evaluation runs it (results/diagnostics/replay.py:
96x96, JPEG 90, h_e = 6, l = 1, one thread) on the hard variant, and prints per seed: success or
reason, the horizontal distance [mm] of the TCP from the bore centre at the first touch (0.5 N) and
at the end, from the drawn (seen) hole centre at the end, the share of control steps in contact,
and the median contact force [N] there. The bore is 10.4 mm wide (0.2 mm clearance a side); it
sits 3-5.5 mm from where the plate is drawn.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "diagnostics"))
from replay import TOUCH_N, first_touch_xy, replay_setup  # noqa: E402

from pipelines.evaluate import run_trial  # noqa: E402
from pipelines.sim.env import make_env  # noqa: E402

_, runner, adapter = replay_setup(sys.argv[1], "hole_insert")
env = make_env("hole_insert", seed=0, image_size=(96, 96), variant="hard")
print("seed      outcome                   first touch  end   end (seen)  contact  median F")
for seed in (int(s) for s in sys.argv[2:]):
    trial = run_trial(env, runner, adapter, seed)
    p = env.params
    bore = np.array([p["hole_x_m"], p["hole_y_m"]])
    off = p["bore_offset_m"] * np.array([np.cos(p["bore_offset_dir_rad"]), np.sin(p["bore_offset_dir_rad"])])
    first = first_touch_xy(trial)
    end = trial.tcp_pos_m[-1, :2]
    touching = trial.true_force_n > TOUCH_N
    first_mm = np.nan if first is None else 1e3 * np.linalg.norm(first - bore)
    force = np.median(trial.true_force_n[touching]) if touching.any() else 0.0
    print(
        f"{seed}  {trial.reason[:24]:24s}  {first_mm:6.1f}     {1e3 * np.linalg.norm(end - bore):5.1f}  "
        f"{1e3 * np.linalg.norm(end - (bore - off)):5.1f}       {touching.mean():4.2f}     {force:4.1f}"
    )
