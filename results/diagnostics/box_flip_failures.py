"""How a box_flip policy fails: the box's tilt and the contact force when the force first passes 11 N.

    MUJOCO_GL=egl python results/diagnostics/box_flip_failures.py CHECKPOINT 900000 900001 ...

Runs irdp-eval's trial loop (`pipelines.evaluate.run_trial`; 96x96 camera and images, JPEG 90,
h_e = 6, l = 1) with the environment's step wrapped to log, per control step, the box's tilt and
the noise-free contact force (world x and z). Prints per seed: outcome, first contact, the
largest tilt, the tilt and force when the force first passed 11 N, and at the end.
Pressing on the flat box shows as tilt ~0 with the force along +z; pushing the back face too
hard as a small tilt with the force along -x (results/README.md, "Levers measured at stop 9").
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
env = make_env("box_flip", seed=0, image_size=(96, 96))
adapter = ObservationAdapter(policy.config.window.wrench_key, (96, 96), 90, 0.0)
runner = make_runner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=0))
log: list[tuple[float, float, float, float, float]] = []
env_step = env.step


def logged_step(pos, quat):
    res = env_step(pos, quat)
    w = env.true_wrench_world()
    log.append((env.t_ns / 1e9, np.rad2deg(env.task.tilt_rad(env)), res.max_force_n, w[0], w[2]))
    return res


env.step = logged_step
for seed in (int(s) for s in sys.argv[2:]):
    log.clear()
    trial = run_trial(env, runner, adapter, seed)
    a = np.array(log)
    touch = a[a[:, 2] > 0.5, 0]
    high = a[a[:, 2] > 11.0]
    first = (
        f"first > 11 N at {high[0, 0]:.1f} s: tilt {high[0, 1]:.0f} deg, Fx {high[0, 3]:.1f} Fz {high[0, 4]:.1f} N"
        if len(high)
        else ""
    )
    print(
        seed,
        "success" if trial.success else "FAIL",
        f"| touch {touch[0] if len(touch) else -1:.1f} s, end {a[-1, 0]:.1f} s,"
        f" max tilt {a[:, 1].max():.0f} deg | {first} | end: tilt {a[-1, 1]:.0f} deg, Fx {a[-1, 3]:.1f} Fz {a[-1, 4]:.1f} N",
    )
