"""Where a hole_insert policy first touches: the fingertip's distance from the hole centre (results/README.md).

    MUJOCO_GL=egl python results/diagnostics/hole_first_touch.py CHECKPOINT 900000 900001 ...

Runs irdp-eval's trial loop (`pipelines.evaluate.run_trial`; 96x96 camera and images, JPEG 90,
h_e = 6, l = 1) and takes, after the first control period whose noise-free contact force passes
0.5 N, the horizontal distance of the TCP (the fingertip's rest point) from the hole centre. The hole is 11 mm wide
and randomised over +-20 mm; the scripted teacher's first touch is 4-6.5 mm off (the error of
the estimate it is given). Prints the median and 90th percentile, then per seed (* = success).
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
env = make_env("hole_insert", seed=0, image_size=(96, 96))
adapter = ObservationAdapter(policy.config.window.wrench_key, (96, 96), 90, 0.0)
runner = make_runner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=0))
dist_mm, success = [], []
for seed in (int(s) for s in sys.argv[2:]):
    trial = run_trial(env, runner, adapter, seed)
    hole_xy = np.array([env.params["hole_x_m"], env.params["hole_y_m"]])
    touched = np.flatnonzero(trial.true_force_n > 0.5)  # per control step; the pose after it is row i + 1
    first = trial.tcp_pos_m[min(touched[0] + 1, trial.steps - 1), :2] if touched.size else None
    dist_mm.append(np.nan if first is None else 1e3 * float(np.linalg.norm(first - hole_xy)))
    success.append(trial.success)
d = np.asarray(dist_mm)
print(
    f"{sys.argv[1]}: first touch from the hole centre: median {np.nanmedian(d):.1f} mm, "
    f"90th percentile {np.nanpercentile(d, 90):.1f} mm; {sum(success)}/{len(success)} successes"
)
print("  " + " ".join(f"{x:.0f}{'*' if ok else ''}" for x, ok in zip(d, success, strict=True)))
