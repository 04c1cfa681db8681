"""What hard switch_toggle rollouts do: the detent against the press (results/hard/README.md).

    MUJOCO_GL=egl python results/hard/switch_rollouts.py CHECKPOINT SEED...

Runs irdp-eval's trial loop as the reproduction's evaluation runs it (results/diagnostics/replay.py:
96x96, JPEG 90, h_e = 6, l = 1, one thread) on the hard variant, and prints per seed: success or
reason, the switch's detent threshold [N] (hidden from the policy), the largest contact force of the
trial [N], whether the detent gave, and the share of control steps in contact.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "diagnostics"))
from replay import TOUCH_N, replay_setup  # noqa: E402

from pipelines.evaluate import run_trial  # noqa: E402
from pipelines.sim.env import make_env  # noqa: E402

_, runner, adapter = replay_setup(sys.argv[1], "switch_toggle")
env = make_env("switch_toggle", seed=0, image_size=(96, 96), variant="hard")
print("seed      outcome                                 detent  peak F  gave  contact")
for seed in (int(s) for s in sys.argv[2:]):
    trial = run_trial(env, runner, adapter, seed)
    touching = (trial.true_force_n > TOUCH_N).mean()
    print(
        f"{seed}  {trial.reason[:38]:38s}  {env.params['threshold_n']:5.1f}   {trial.max_force_n:5.1f}   "
        f"{'yes' if env.task.triggered else 'no ':3s}   {touching:4.2f}"
    )
