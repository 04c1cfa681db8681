"""Where a switch_toggle policy first touches, relative to the rocker's press point (results/README.md).

    MUJOCO_GL=egl python results/diagnostics/switch_press_point.py \
        runs/reproduce_v2/runs/switch_toggle/implicitrdp/last 1000000 1000010

Replays the evaluation's closed loop (96x96 camera and images, JPEG 90, h_e = 6, l = 1, the
runner reseeded per trial as irdp-eval does) and prints per seed: outcome, the detent threshold,
the first contact's x/y offset from the press point [mm], and when the switch snapped.
"""

import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np  # noqa: E402
import torch  # noqa: E402

from irdp_model.inference import InferenceConfig, make_runner  # noqa: E402
from irdp_model.policy import Policy  # noqa: E402
from pipelines.evaluate import ObservationAdapter  # noqa: E402
from pipelines.sim.env import make_env  # noqa: E402

torch.set_num_threads(1)
policy = Policy.load(sys.argv[1])
env = make_env("switch_toggle", seed=0, image_size=(96, 96))
adapter = ObservationAdapter(policy.config.window.wrench_key, (96, 96), 90, 0.0)
runner = make_runner(policy, InferenceConfig(exec_horizon=6, latency_steps=1, seed=0))
for seed in range(int(sys.argv[2]), int(sys.argv[3])):
    obs = env.reset(seed)
    runner.reset(seed)
    adapter.reset()
    press_xy = env.task.press_point(env)[:2].copy()
    contact_mm, snap, peak_n = None, None, 0.0
    while True:
        target = runner.act(adapter.row(obs, policy.config.window.use_images))
        res = env.step(target.pos_m, target.quat_xyzw)
        obs, peak_n = res.obs, max(peak_n, res.max_force_n)
        if contact_mm is None and res.max_force_n > 0.5:
            contact_mm = np.round(1000 * (obs.tcp_pos_m[:2] - press_xy), 1)
        if snap is None and env.task.triggered:
            snap = f"snapped at {obs.t_ns / 1e9:.1f} s, peak {peak_n:.1f} N"
        if res.done:
            break
    print(seed, "success" if res.success else res.reason, f"| threshold {env.params['threshold_n']:.1f} N | contact offset {contact_mm} mm |",
          snap or f"no snap, peak {peak_n:.1f} N")
