"""Where a switch_toggle policy first touches, relative to the rocker's press point (results/README.md).

    MUJOCO_GL=egl python results/diagnostics/switch_press_point.py \
        runs/reproduce_v2/runs/switch_toggle/implicitrdp/last 1000000 1000010

Runs irdp-eval's trial loop (`pipelines.evaluate.run_trial`; 96x96 camera and images, JPEG 90,
h_e = 6, l = 1, the runner reseeded per trial) and prints per seed: outcome, the detent
threshold, the first contact's x/y offset from the press point [mm], whether the switch snapped
and the peak force.
"""

import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np  # noqa: E402
import torch  # noqa: E402

from irdp_model.inference import InferenceConfig, make_runner  # noqa: E402
from irdp_model.policy import Policy  # noqa: E402
from pipelines.evaluate import ObservationAdapter, run_trial  # noqa: E402
from pipelines.sim.env import make_env  # noqa: E402

torch.set_num_threads(1)
policy = Policy.load(sys.argv[1])
env = make_env("switch_toggle", seed=0, image_size=(96, 96))
adapter = ObservationAdapter(policy.config.window.wrench_key, (96, 96), 90, 0.0)
runner = make_runner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=0))
for seed in range(int(sys.argv[2]), int(sys.argv[3])):
    env.reset(seed)
    press_xy = env.task.press_point(env)[:2].copy()  # before any contact: the trial resets to the same scene
    trial = run_trial(env, runner, adapter, seed)
    touched = np.flatnonzero(trial.true_force_n > 0.5)  # per control step; the pose after it is row i + 1
    offset = (
        None
        if touched.size == 0
        else np.round(1000 * (trial.tcp_pos_m[min(touched[0] + 1, trial.steps - 1), :2] - press_xy), 1)
    )
    print(
        seed,
        "success" if trial.success else trial.reason,
        f"| threshold {env.params['threshold_n']:.1f} N | contact offset {offset} mm |",
        f"{'snapped' if env.task.triggered else 'no snap'}, peak {trial.max_force_n:.1f} N",
    )
