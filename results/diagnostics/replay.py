"""The set-up the rollout diagnostics share: irdp-eval's trial loop as the tables ran it.

96x96 camera and images, JPEG 90, h_e = 6, l = 1, one torch thread (`pipelines.evaluate.run_trial`
drives the returned runner). Imported by the scripts beside it, which run as
`python results/diagnostics/NAME.py` (this folder is then on sys.path).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np  # noqa: E402
import torch  # noqa: E402

from irdp_model.inference import InferenceConfig, make_runner  # noqa: E402
from irdp_model.policy import Policy  # noqa: E402
from pipelines.evaluate import ObservationAdapter  # noqa: E402
from pipelines.sim.env import make_env  # noqa: E402

TOUCH_N = 0.5  # noise-free contact force that counts as the first touch


def replay_setup(checkpoint: str, task: str, variant: str = "nominal"):
    """(env, runner, adapter) for `run_trial(env, runner, adapter, seed)` with `checkpoint` on `task`'s `variant`."""
    torch.set_num_threads(1)
    policy = Policy.load(checkpoint)
    env = make_env(task, seed=0, image_size=(96, 96), variant=variant)
    adapter = ObservationAdapter(policy.config.window.wrench_key, (96, 96), 90, 0.0)
    runner = make_runner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=0))
    return env, runner, adapter


def first_touch_xy(trial) -> np.ndarray | None:
    """The TCP's (x, y) [m] right after the first control step whose contact force passed TOUCH_N, or None."""
    touched = np.flatnonzero(trial.true_force_n > TOUCH_N)  # per control step; the pose after it is row i + 1
    return trial.tcp_pos_m[min(touched[0] + 1, trial.steps - 1), :2] if touched.size else None
