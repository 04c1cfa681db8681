"""Teacher-forced next-step error of a checkpoint on its validation episodes (results/README.md).

    python results/diagnostics/next_step_error.py runs/reproduce_v2/runs/box_flip/implicitrdp/last \
        runs/reproduce_v2/data/box_flip.zarr

For every validation window: one DDIM chunk from the recorded images, proprioception and wrench
(as in training), and the same with the wrench rows of steps after "now" replaced by the newest
reading (what a runner has to do; with window.fast_lag_steps = 1 the next step's row is observed,
so the two agree). Printed: the mean predicted-vs-recorded error of the next
step's relative position, and the slope of predicted on recorded steps, split by whether the
fingertip touches anything (|F| >= 0.5 N "now").
"""

import sys

import numpy as np
import torch

from irdp_data.store import open_dataset
from irdp_model.policy import Policy
from irdp_model.windows import WindowDataset, split_episodes

torch.set_num_threads(1)
policy = Policy.load(sys.argv[1])
w = policy.config.window
ds = open_dataset(sys.argv[2])
_, val = split_episodes(ds.n_episodes, w.val_fraction, policy.config.train.seed)
windows = WindowDataset(sys.argv[2], w, val, augment=False)
h_o, lag = w.n_obs_steps, w.fast_lag_steps
now = h_o - 1 + lag  # index of the wrench row of step t in the window's (lagged) rows
gen = torch.Generator().manual_seed(0)
rec, pred, held, force = [], [], [], []
with torch.no_grad():
    for i in range(len(windows)):
        s = windows[i]
        slow = policy.model.encode_slow(
            s["images"][None], policy.normalizer.normalize("proprio", s["proprio"][None]), None
        )
        noise = policy.initial_noise(gen)
        out = []
        for hold in (False, True):
            wrench = s["wrench"][None].clone()
            if hold:
                wrench[:, now + 1 :] = wrench[:, now : now + 1]
            fast = (
                policy.model.encode_fast(policy.normalizer.normalize("wrench", wrench))
                if policy.model.uses_fast
                else None
            )
            x = policy.sample(slow, fast, noise.clone())
            out.append(policy.normalizer.unnormalize("action", x[0]).numpy()[h_o, :3])
        rec.append(s["action"][h_o, :3].numpy())
        pred.append(out[0])
        held.append(out[1])
        force.append(float(np.linalg.norm(s["wrench"][now, :3].numpy())))
rec, pred, held, force = map(np.asarray, (rec, pred, held, force))
for name, m in (("free", force < 0.5), ("contact", force >= 0.5), ("all", np.ones_like(force, bool))):
    t = rec[m]
    slope = lambda p, t=t: float((p * t).sum() / (t * t).sum())  # noqa: E731
    print(
        f"{name:8s} n={m.sum():4d} step {1e3 * np.linalg.norm(t, axis=1).mean():5.2f} mm | "
        f"error {1e3 * np.linalg.norm(pred[m] - t, axis=1).mean():5.2f} mm, slope {slope(pred[m]):.2f} | "
        f"held wrench: error {1e3 * np.linalg.norm(held[m] - t, axis=1).mean():5.2f} mm, slope {slope(held[m]):.2f}"
    )
