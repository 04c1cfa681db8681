import numpy as np
import pytest
import torch

from irdp_data.errors import ConfigError, DatasetError
from irdp_data.store import open_dataset
from irdp_model.actions import to_relative
from irdp_model.windows import (
    WindowBatchSampler,
    WindowConfig,
    WindowDataset,
    action_dim,
    collate,
    image_transform,
    proprio_dim,
    split_episodes,
)


def _cfg(**kw) -> WindowConfig:
    return WindowConfig(image_hw=(24, 24), crop_hw=(20, 20), **kw)


def test_windows_pad_by_repeating_edge_frames(tiny_dataset) -> None:
    cfg = _cfg()
    ds = WindowDataset(tiny_dataset, cfg, episodes=[1])
    raw = open_dataset(tiny_dataset).episode(1)
    n = len(raw["tcp_pos"])
    assert len(ds) == n
    # first window (t = 0): the observed step before the episode repeats row 0
    rows0 = ds.chunk_rows[0] - ds.chunk_rows[0].min()
    assert rows0.tolist() == [0, 0] + list(range(1, 15))
    # last window (t = n-1): the future rows repeat the last row
    last = ds.chunk_rows[-1] - ds.chunk_rows[0].min()
    assert last.tolist() == [n - 2, n - 1] + [n - 1] * 14


def test_sample_contents_match_the_store(tiny_dataset) -> None:
    cfg = _cfg()
    ds = WindowDataset(tiny_dataset, cfg, episodes=[0, 2])
    raw = open_dataset(tiny_dataset).episode(2)
    n0 = open_dataset(tiny_dataset).episode_lengths[0]
    t = 10
    s = ds[int(n0) + t]
    rows = np.arange(t - 1, t - 1 + 16)
    ref_p, ref_q = raw["tcp_pos"][t].astype(np.float64), raw["tcp_quat"][t].astype(np.float64)
    rel = to_relative(raw["tcp_pos"][rows], raw["tcp_quat"][rows], ref_p, ref_q, "euler")
    np.testing.assert_allclose(s["action"][:, :6].numpy(), rel, atol=1e-6)
    np.testing.assert_allclose(s["action"][:, 9].numpy(), raw["stiffness"][rows], rtol=1e-6)
    # the fast wrench row paired with action row j is the reading one step earlier (fast_lag_steps = 1)
    np.testing.assert_allclose(s["wrench"].numpy(), raw["wrench_tcp"][rows - 1], atol=1e-6)
    # the pose action at t (chunk row h_o - 1) is the identity, and so is the proprio at t
    np.testing.assert_allclose(s["action"][1, :6].numpy(), 0.0, atol=1e-6)
    np.testing.assert_allclose(s["proprio"][-1].numpy(), np.concatenate([np.zeros(6), raw["tcp_pos"][t]]), atol=1e-6)
    assert s["images"].shape == (2, 3, 20, 20) and s["images"].dtype == torch.float32
    centre = raw["camera0_rgb"][t, 2:22, 2:22].astype(np.float32) / 255.0
    np.testing.assert_allclose(s["images"][1].permute(1, 2, 0).numpy(), centre, atol=1e-6)


@pytest.mark.parametrize("lag", [0, 1, 2])
def test_fast_wrench_rows_lag_the_action_rows(tiny_dataset, lag: int) -> None:
    cfg = _cfg(fast_lag_steps=lag, aux_target="force")
    ds = WindowDataset(tiny_dataset, cfg, episodes=[1])
    raw = open_dataset(tiny_dataset).episode(1)
    h_o = cfg.n_obs_steps
    for t in (0, 1, 7):
        s = ds[t]
        rows = np.clip(np.arange(t - h_o + 1, t - h_o + 1 + cfg.horizon), 0, None)
        np.testing.assert_allclose(s["wrench"].numpy(), raw["wrench_tcp"][np.clip(rows - lag, 0, None)], atol=1e-6)
        # the observed steps sit at rows lag .. lag + h_o - 1 (a model without SSL takes them there)
        np.testing.assert_allclose(s["wrench"][lag : lag + h_o].numpy(), raw["wrench_tcp"][rows[:h_o]], atol=1e-6)
        # the force-prediction target stays the wrench at the action's own step
        np.testing.assert_allclose(s["action"][:, 6:].numpy(), raw["wrench_tcp"][rows], atol=1e-6)
    with pytest.raises(ConfigError, match="fast_lag_steps"):
        _cfg(fast_lag_steps=15)


def test_action_stats_are_per_chunk_row(tiny_dataset) -> None:
    cfg = _cfg()
    lo, hi = WindowDataset(tiny_dataset, cfg, episodes=[0, 1]).lowdim_stats()["action"]
    assert lo.shape == hi.shape == (cfg.horizon, action_dim(cfg))
    np.testing.assert_allclose(hi[cfg.n_obs_steps - 1, :6], 0.0, atol=1e-6)  # the pose at "now" is the reference
    np.testing.assert_allclose(lo[cfg.n_obs_steps - 1, :6], 0.0, atol=1e-6)
    span = (hi - lo)[:, 0]
    assert span[-1] > 3 * span[cfg.n_obs_steps]  # far rows spread wider than the next step


@pytest.mark.parametrize(
    "kw, a_dim, p_dim",
    [
        ({}, 10, 9),
        ({"aux_target": "none"}, 6, 9),
        ({"aux_target": "force"}, 12, 9),
        ({"rotation": "6d"}, 13, 12),
        ({"relative_actions": False}, 10, 6),
    ],
)
def test_variant_dimensions(tiny_dataset, kw, a_dim, p_dim) -> None:
    cfg = _cfg(**kw)
    assert (action_dim(cfg), proprio_dim(cfg)) == (a_dim, p_dim)
    s = WindowDataset(tiny_dataset, cfg, episodes=[0])[3]
    assert s["action"].shape == (16, a_dim) and s["proprio"].shape == (2, p_dim)


def test_augmentation_is_seeded_per_sample(tiny_dataset) -> None:
    ds = WindowDataset(tiny_dataset, _cfg(), episodes=[0])
    a, b, c = ds[(5, (0, 0, 1))], ds[(5, (0, 0, 1))], ds[(5, (0, 0, 2))]
    assert torch.equal(a["images"], b["images"])
    assert not torch.equal(a["images"], c["images"])
    assert torch.equal(a["action"], c["action"])  # augmentation touches images only
    assert float(a["images"].min()) >= 0.0 and float(a["images"].max()) <= 1.0


def test_image_transform_resizes_then_centre_crops() -> None:
    frames = np.random.default_rng(0).integers(0, 255, (2, 48, 64, 3), dtype=np.uint8)
    out = image_transform(frames, WindowConfig(image_hw=(24, 32), crop_hw=(20, 28)), None)
    assert out.shape == (2, 3, 20, 28)


def test_episode_split_is_disjoint_and_seeded() -> None:
    train, val = split_episodes(20, 0.1, seed=3)
    assert len(val) == 2 and not set(train) & set(val) and sorted(train + val) == list(range(20))
    assert split_episodes(20, 0.1, seed=3) == (train, val)
    assert split_episodes(1, 0.1, seed=0) == ([0], [])
    assert split_episodes(3, 0.0, seed=0) == ([0, 1, 2], [])


def test_sampler_resumes_and_shards() -> None:
    full = WindowBatchSampler(50, 8, seed=1)
    it = iter(full)
    first = [next(it) for _ in range(10)]  # crosses an epoch boundary (6 steps per epoch)
    resumed = iter(WindowBatchSampler(50, 8, seed=1, start_step=4))
    assert [next(resumed) for _ in range(6)] == first[4:]
    r0, r1 = iter(WindowBatchSampler(50, 8, 1, 0, 0, 2)), iter(WindowBatchSampler(50, 8, 1, 0, 1, 2))
    assert next(r0) + next(r1) == first[0]
    epoch0 = [w for batch in first[:6] for w, _ in batch]
    assert len(set(epoch0)) == 48  # no repeats inside an epoch
    with pytest.raises(ConfigError, match="multiple of the world size"):
        WindowBatchSampler(50, 7, 0, world_size=2)


def test_batches_do_not_depend_on_worker_count(tiny_dataset) -> None:
    ds = WindowDataset(tiny_dataset, _cfg(), episodes=[0, 1])
    batches = []
    for workers in (0, 2):
        loader = torch.utils.data.DataLoader(
            ds, batch_sampler=WindowBatchSampler(len(ds), 4, seed=0), num_workers=workers, collate_fn=collate
        )
        it = iter(loader)
        batches.append([next(it) for _ in range(3)])
        del it
    for a, b in zip(*batches):
        assert all(torch.equal(a[k], b[k]) for k in a)


def test_bad_inputs_are_reported(tiny_dataset, tmp_path) -> None:
    with pytest.raises(DatasetError, match="not an irdp dataset"):
        WindowDataset(tmp_path, _cfg())
    with pytest.raises(DatasetError, match=r"missing arrays \['camera1_rgb'\]"):
        WindowDataset(tiny_dataset, _cfg(image_key="camera1_rgb"))
    with pytest.raises(ConfigError, match="crop_hw"):
        WindowConfig(image_hw=(24, 24), crop_hw=(30, 30))


def test_windows_without_images(tiny_dataset) -> None:
    from irdp_model.config import resolve_config
    from irdp_model.policy import build_model

    cfg = _cfg(image_key="")
    s = WindowDataset(tiny_dataset, cfg, episodes=[0])[4]
    assert "images" not in s
    run_cfg = resolve_config("default", None, {"window": {"image_key": ""}, "model": {"d_model": 32, "n_layers": 1}})
    model = build_model(run_cfg)
    assert model.vision is None
    b = collate([s, s])
    out = model(None, b["proprio"], b["wrench"], b["action"], torch.tensor([1, 2]))
    assert out.shape == b["action"].shape
