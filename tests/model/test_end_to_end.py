"""Recording (MCAP, real writer) -> irdp-data ingest -> irdp-train -> Policy.load -> predict_chunk."""

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parents[1] / "data"))
from recording_factory import write_recording  # noqa: E402
from synthetic import train_argv  # noqa: E402

from irdp_data.cli import main as data_main
from irdp_data.store import open_dataset
from irdp_model.policy import Policy
from irdp_model.train import main as train_main


def test_ingest_train_load_predict(tmp_path, tiny_overrides) -> None:
    recs = []
    for i in range(2):
        recs.append(tmp_path / f"demo{i}.mcap")
        write_recording(recs[-1], "mcap", duration_s=3.0 + i, image_wh=(32, 24))
    data = tmp_path / "demo.zarr"
    assert data_main(["ingest", *map(str, recs), "--out", str(data), "--no-progress"]) == 0
    ds = open_dataset(data)
    assert ds.n_episodes == 2
    tiny_overrides["window"].update({"image_hw": [24, 32], "crop_hw": [20, 28], "val_fraction": 0.5})
    args = train_argv(data, tmp_path / "run", tiny_overrides, "--max-steps", "3")
    assert train_main(args) == 0
    policy = Policy.load(tmp_path / "run" / "last")
    ep = ds.episode(1)
    t = 12
    obs = {
        "images": ep["camera0_rgb"][t - 1 : t + 1],
        "tcp_pos": ep["tcp_pos"][t - 1 : t + 1],
        "tcp_quat": ep["tcp_quat"][t - 1 : t + 1],
        "wrench": ep["wrench_tcp"][t - 1 : t + 1],
    }
    chunk = policy.predict_chunk(obs, torch.Generator().manual_seed(0))
    assert chunk.pos_m.shape == (16, 3) and np.isfinite(chunk.pos_m).all()
    assert chunk.stiffness_n_per_m.shape == (16,)
    # closed-loop building blocks: slow once, fast per step, prefix sampling (Alg. 1)
    slow = policy.encode_slow(obs["images"], obs["tcp_pos"], obs["tcp_quat"])
    noise = policy.initial_noise(torch.Generator().manual_seed(0))
    fast = policy.encode_fast(ep["wrench_tcp"][t - 1 : t + 2])
    prefix = policy.decode(policy.sample(slow, fast, noise[:, :3]), obs["tcp_pos"][-1], obs["tcp_quat"][-1])
    assert prefix.pos_m.shape == (3, 3)
