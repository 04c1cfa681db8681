"""How much a checkpoint's next targets follow the force (teacher-forced, validation contact windows).

    python results/diagnostics/force_sensitivity.py CHECKPOINT DATASET [DF_N]

For every second validation window whose wrench "now" exceeds 1 N: the chunk from the recorded
images, proprioception and wrench (as in training), and again with DF_N newtons (default 2) more
along the measured force in every wrench row from "now" on, with the same initial noise. Printed:
how far the targets of the next four steps move along that force (positive: backing off), in mm.
The scripted box_flip teacher's force loop backs off 0.6 mm per newton over its target in one
control period (0.006 m/s/N x 0.1 s), so 1.2 mm for 2 N at the next step.
ImplicitRDP models and RDP (whose tokenizer decodes a sampled latent with the wrench) both work.
"""

import sys

import numpy as np
import torch

from irdp_data.store import open_dataset
from irdp_model.policy import Policy
from irdp_model.windows import WindowDataset, split_episodes

torch.set_num_threads(1)
policy = Policy.load(sys.argv[1])
df_n = float(sys.argv[3]) if len(sys.argv) > 3 else 2.0
w = policy.config.window
_, val = split_episodes(open_dataset(sys.argv[2]).n_episodes, w.val_fraction, policy.config.train.seed)
windows = WindowDataset(sys.argv[2], w, val, augment=False)
h_o = w.n_obs_steps
now = h_o - 1 + w.fast_lag_steps  # the wrench row of step t in the window's (lagged) rows
is_rdp = hasattr(policy, "decode_latent")
gen = torch.Generator().manual_seed(0)


def chunk_positions(s: dict, slow, start: torch.Tensor, wrench: torch.Tensor) -> np.ndarray:
    if is_rdp:
        x = policy.decode_latent(start, wrench.numpy())
    else:
        fast = policy.model.encode_fast(policy.normalizer.normalize("wrench", wrench[None]))
        x = policy.sample(slow, fast, start.clone())
    return policy.normalizer.unnormalize("action", x[0]).numpy()[:, :3]


moves = []
with torch.no_grad():
    for i in range(0, len(windows), 2):
        s = windows[i]
        f_now = s["wrench"][now, :3].numpy()
        if np.linalg.norm(f_now) < 1.0:
            continue
        u = f_now / np.linalg.norm(f_now)
        proprio = policy.normalizer.normalize("proprio", s["proprio"][None])
        slow = policy.model.encode_slow(s["images"][None], proprio, None)
        noise = policy.initial_noise(gen)
        start = policy.sample_latent(slow, noise) if is_rdp else noise
        more = s["wrench"].clone()
        more[now:, :3] += df_n * torch.as_tensor(u, dtype=more.dtype)
        delta = chunk_positions(s, slow, start, more) - chunk_positions(s, slow, start, s["wrench"])
        moves.append([delta[h_o + k] @ u for k in range(4)])
m = 1e3 * np.asarray(moves)
print(f"{sys.argv[1]}: {len(m)} contact windows, +{df_n:g} N along the measured force from now on")
for k in range(4):
    print(f"  step now+{k + 1}: moves {np.mean(m[:, k]):+.2f} mm along the force (median {np.median(m[:, k]):+.2f})")
