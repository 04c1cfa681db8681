"""Where a switch_toggle policy first touches, relative to the rocker's press point (results/README.md).

    MUJOCO_GL=egl python results/diagnostics/switch_press_point.py \
        runs/reproduce_v2/runs/switch_toggle/implicitrdp/last 1000000 1000010

Runs irdp-eval's trial loop (`pipelines.evaluate.run_trial`; 96x96 camera and images, JPEG 90,
h_e = 6, l = 1, the runner reseeded per trial) and prints per seed: outcome, the detent
threshold, the first contact's x/y offset from the press point [mm], whether the switch snapped
and the peak force.
"""

import sys

import numpy as np
from replay import first_touch_xy, replay_setup

from pipelines.evaluate import run_trial

env, runner, adapter = replay_setup(sys.argv[1], "switch_toggle")
for seed in range(int(sys.argv[2]), int(sys.argv[3])):
    env.reset(seed)
    press_xy = env.task.press_point(env)[:2].copy()  # before any contact: the trial resets to the same scene
    trial = run_trial(env, runner, adapter, seed)
    first = first_touch_xy(trial)
    offset = None if first is None else np.round(1000 * (first - press_xy), 1)
    print(
        seed,
        "success" if trial.success else trial.reason,
        f"| threshold {env.params['threshold_n']:.1f} N | contact offset {offset} mm |",
        f"{'snapped' if env.task.triggered else 'no snap'}, peak {trial.max_force_n:.1f} N",
    )
