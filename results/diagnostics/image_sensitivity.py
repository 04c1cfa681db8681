"""How much a checkpoint's chunk depends on its images (teacher-forced; results/README.md).

    python results/diagnostics/image_sensitivity.py CHECKPOINT DATASET

For 16 windows spread over the first 8 training episodes, the chunk from the recorded images,
proprioception and wrench (as in training), and again with the images of another of those
windows (the list reversed), with the same initial noise. Printed: the mean error of the last
row's position against the recorded one with its own and with the other images, how far the
swap moves it, and the recorded last rows' spread. A policy that looks moves by about the
spread; one that predicts from its proprioception barely moves.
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
train, _ = split_episodes(open_dataset(sys.argv[2]).n_episodes, w.val_fraction, policy.config.train.seed)
windows = WindowDataset(sys.argv[2], w, list(train)[:8], augment=False)
gen = torch.Generator().manual_seed(0)


def last_row(s: dict, images: torch.Tensor, noise: torch.Tensor) -> np.ndarray:
    proprio = policy.normalizer.normalize("proprio", s["proprio"][None])
    slow = policy.model.encode_slow(images[None], proprio, None)
    fast = policy.model.encode_fast(policy.normalizer.normalize("wrench", s["wrench"][None]))
    x = policy.sample(slow, fast, noise.clone())
    return policy.normalizer.unnormalize("action", x[0]).numpy()[-1, :3]


picked = list(range(0, min(len(windows), 400), 25))
rec, own, other = [], [], []
with torch.no_grad():
    for a, b in zip(picked, picked[::-1], strict=True):
        sa, sb = windows[a], windows[b]
        noise = policy.initial_noise(gen)
        rec.append(sa["action"][-1, :3].numpy())
        own.append(last_row(sa, sa["images"], noise))
        other.append(last_row(sa, sb["images"], noise))
rec, own, other = (1e3 * np.asarray(v) for v in (rec, own, other))
err = lambda p: np.linalg.norm(p - rec, axis=1).mean()  # noqa: E731
print(
    f"{sys.argv[1]}: last chunk row, error with its own images {err(own):.1f} mm, with another window's "
    f"{err(other):.1f} mm; the swap moves it {np.linalg.norm(own - other, axis=1).mean():.1f} mm; "
    f"recorded spread {np.linalg.norm(rec - rec.mean(0), axis=1).mean():.1f} mm"
)
