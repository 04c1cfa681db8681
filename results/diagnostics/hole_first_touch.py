"""Where a hole_insert policy first touches: the fingertip's distance from the hole centre (results/README.md).

    MUJOCO_GL=egl python results/diagnostics/hole_first_touch.py CHECKPOINT 900000 900001 ...

Runs irdp-eval's trial loop (`pipelines.evaluate.run_trial`; 96x96 camera and images, JPEG 90,
h_e = 6, l = 1) and takes, after the first control period whose noise-free contact force passes
0.5 N, the horizontal distance of the TCP (the fingertip's rest point) from the hole centre. The hole is 11 mm wide
and randomised over +-20 mm; the scripted teacher's first touch is 4-6.5 mm off (the error of
the estimate it is given). Prints the median and 90th percentile, then per seed (* = success).
"""

import sys

import numpy as np
from replay import first_touch_xy, replay_setup

from pipelines.evaluate import run_trial

env, runner, adapter = replay_setup(sys.argv[1], "hole_insert")
dist_mm, success = [], []
for seed in (int(s) for s in sys.argv[2:]):
    trial = run_trial(env, runner, adapter, seed)
    hole_xy = np.array([env.params["hole_x_m"], env.params["hole_y_m"]])
    first = first_touch_xy(trial)
    dist_mm.append(np.nan if first is None else 1e3 * float(np.linalg.norm(first - hole_xy)))
    success.append(trial.success)
d = np.asarray(dist_mm)
print(
    f"{sys.argv[1]}: first touch from the hole centre: median {np.nanmedian(d):.1f} mm, "
    f"90th percentile {np.nanpercentile(d, 90):.1f} mm; {sum(success)}/{len(success)} successes"
)
print("  " + " ".join(f"{x:.0f}{'*' if ok else ''}" for x, ok in zip(d, success, strict=True)))
