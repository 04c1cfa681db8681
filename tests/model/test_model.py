import pytest
import torch

from irdp_data.errors import ConfigError
from irdp_model.diffusion import DiffusionConfig, NoiseSchedule, ddim_sample
from irdp_model.model import ImplicitRDP, ModelConfig, ResNet18GN, SpatialSoftmax

H, HO, A, P = 16, 2, 10, 9


def _model(**kw) -> ImplicitRDP:
    torch.manual_seed(0)
    cfg = ModelConfig(
        d_model=32, n_layers=2, n_heads=4, vision_width=16, dropout=0.0, unet_dims=(32, 64), time_dim=32, **kw
    )
    return ImplicitRDP(cfg, action_dim=A, proprio_dim=P, horizon=H, n_obs_steps=HO).eval()


def _inputs(b: int = 3, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.rand((b, HO, 3, 24, 24), generator=g),
        torch.randn((b, HO, P), generator=g),
        torch.randn((b, H, 6), generator=g),
        torch.randn((b, H, A), generator=g),
        torch.tensor([3, 40, 99][:b]),
    )


@torch.no_grad()
@pytest.mark.parametrize("s", [0, 5, 14])
def test_future_force_and_action_tokens_do_not_change_the_past_exactly(s: int) -> None:
    m = _model()
    img, pr, w, x, k = _inputs()
    slow = m.encode_slow(img, pr)
    ref = m.denoise(x, k, slow, m.encode_fast(w))
    w2, x2 = w.clone(), x.clone()
    w2[:, s + 1 :] += 3.0
    out_f = m.denoise(x, k, slow, m.encode_fast(w2))
    x2[:, s + 1 :] -= 2.0
    out_a = m.denoise(x2, k, slow, m.encode_fast(w))
    assert torch.equal(out_f[:, : s + 1], ref[:, : s + 1]) and torch.equal(out_a[:, : s + 1], ref[:, : s + 1])
    # and the future does react (the test could fail)
    assert (out_f[:, s + 1 :] - ref[:, s + 1 :]).abs().max() > 1e-3
    assert (out_a[:, s + 1 :] - ref[:, s + 1 :]).abs().max() > 1e-3


@torch.no_grad()
def test_force_token_s_reaches_action_s() -> None:
    m = _model()
    img, pr, w, x, k = _inputs()
    slow = m.encode_slow(img, pr)
    ref = m.denoise(x, k, slow, m.encode_fast(w))
    w2 = w.clone()
    w2[:, 6] += 3.0
    out = m.denoise(x, k, slow, m.encode_fast(w2))
    assert torch.equal(out[:, :6], ref[:, :6]) and (out[:, 6] - ref[:, 6]).abs().max() > 1e-3


@torch.no_grad()
def test_prefix_equals_full_length_call_bit_for_bit() -> None:
    m = _model()
    img, pr, w, x, k = _inputs()
    slow = m.encode_slow(img, pr)
    full = m.denoise(x, k, slow, m.encode_fast(w))
    for length in range(1, H + 1):
        fast = m.encode_fast(w[:, :length])
        assert fast.shape == (3, length, 32)
        assert torch.equal(m.denoise(x[:, :length], k, slow, fast), full[:, :length])


@torch.no_grad()
def test_streaming_ddim_prefixes_equal_the_one_shot_chunk() -> None:
    # Alg. 1: the same cached noise and slow tokens; each step denoises a longer prefix
    m = _model()
    img, pr, w, x, _ = _inputs(b=1)
    sched = NoiseSchedule(DiffusionConfig(inference_steps=4))
    slow = m.encode_slow(img, pr)
    full = ddim_sample(lambda z, kk: m.denoise(z, kk, slow, m.encode_fast(w)), x, sched)
    for length in range(1, H + 1):
        fast = m.encode_fast(w[:, :length])
        prefix = ddim_sample(lambda z, kk, fast=fast: m.denoise(z, kk, slow, fast), x[:, :length], sched)
        assert torch.equal(prefix, full[:, :length])


@torch.no_grad()
def test_slow_cache_is_what_denoise_would_compute() -> None:
    m = _model()
    img, pr, w, x, k = _inputs()
    slow = m.encode_slow(img, pr)
    assert len(slow.kv) == 2 and slow.kv[0][0].shape == (3, 4, 2 * HO, 8)
    uncached = type(slow)(tokens=slow.tokens)
    fast = m.encode_fast(w)
    assert torch.equal(m.denoise(x, k, slow, fast), m.denoise(x, k, uncached, fast))


@torch.no_grad()
@pytest.mark.parametrize(
    "kw",
    [
        {},
        {"force_input": "slow"},
        {"force_input": "none"},
        {"denoiser": "unet", "force_input": "none"},
        {"denoiser": "unet", "force_input": "slow"},
    ],
)
def test_variant_shapes_and_force_use(kw) -> None:
    m = _model(**kw)
    img, pr, w, x, k = _inputs()
    out = m(img, pr, w, x, k)
    assert out.shape == (3, H, A) and torch.isfinite(out).all()
    w2 = w.clone()
    w2[:, HO:] += 5.0  # beyond the observed steps
    changed = not torch.equal(m(img, pr, w2, x, k), out)
    assert changed == (kw.get("force_input", "fast") == "fast")  # only SSL reads the future-aligned force
    w3 = w.clone()
    w3[:, :HO] += 5.0
    assert (not torch.equal(m(img, pr, w3, x, k), out)) == (kw.get("force_input", "fast") != "none")


def test_resnet18_groupnorm_structure() -> None:
    net = ResNet18GN(16)
    convs = [mod for mod in net.modules() if isinstance(mod, torch.nn.Conv2d) and mod.kernel_size != (1, 1)]
    assert len(convs) == 17  # stem + 8 basic blocks x 2 (plus the 1x1 projections) = ResNet-18
    assert not any(isinstance(mod, torch.nn.BatchNorm2d) for mod in net.modules())
    assert net(torch.rand(2, 3, 32, 32)).shape == (2, 128)


@torch.no_grad()
def test_keypoints_are_where_the_feature_is() -> None:
    """A keypoint channel that copies one feature lands on that feature's cell: x then y, in [-1, 1]."""
    kp = SpatialSoftmax(channels=2, keypoints=1)
    kp.logits.weight.zero_()
    kp.logits.weight[0, 1] = 50.0  # sharp: the softmax picks the hottest cell of channel 1
    kp.logits.bias.zero_()
    fmap = torch.zeros(2, 2, 3, 4)
    fmap[0, 1, 0, 3] = 1.0  # top right
    fmap[1, 1, 2, 0] = 1.0  # bottom left
    assert torch.allclose(kp(fmap), torch.tensor([[1.0, -1.0], [-1.0, 1.0]]), atol=1e-4)
    net = ResNet18GN(16, keypoints=8)
    assert net.out_dim == 128 + 16 and net(torch.rand(2, 3, 40, 40)).shape == (2, 144)
    m = _model(vision_keypoints=8)
    assert m.vision_proj.in_features == 144


def test_attention_weights_can_be_recorded() -> None:
    m = _model()
    img, pr, w, x, k = _inputs()
    record: dict = {0: None}
    with torch.no_grad():
        plain = m(img, pr, w, x, k)
        recorded = m.denoise(x, k, *m.encode_window(img, pr, w), record=record)
    torch.testing.assert_close(recorded, plain, rtol=0, atol=1e-5)  # the same forward, weights formed explicitly
    wts = record[0]
    assert wts.shape == (3, 4, H, 1 + 2 * HO + H)
    torch.testing.assert_close(wts.sum(-1), torch.ones(3, 4, H))
    assert float(wts[..., 0, 1 + 2 * HO + 1 :].abs().max()) == 0.0  # action 0 never sees force token 1+
    lay = m.memory_layout()
    assert lay == {"time": slice(0, 1), "image": slice(1, 3), "proprio": slice(3, 5), "force": slice(5, 5 + H)}
    assert _model(force_input="slow").memory_layout()["force"] == slice(5, 7)


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="multiple of n_heads"):
        ModelConfig(d_model=30, n_heads=4)
    with pytest.raises(ConfigError, match="not causal"):
        ModelConfig(denoiser="unet", force_input="fast")


@torch.no_grad()
@pytest.mark.parametrize("lag", [0, 1])
def test_slow_force_of_a_window_is_its_observed_steps_whatever_the_lag(lag: int) -> None:
    torch.manual_seed(0)
    cfg = ModelConfig(d_model=32, n_layers=2, n_heads=4, vision_width=16, dropout=0.0, time_dim=32, force_input="slow")
    m = ImplicitRDP(cfg, action_dim=A, proprio_dim=P, horizon=H, n_obs_steps=HO, fast_lag_steps=lag).eval()
    img, pr, w, _, _ = _inputs()
    slow, _ = m.encode_window(img, pr, w)
    expected = m.encode_slow(img, pr, w[:, lag : lag + HO])
    torch.testing.assert_close(slow.tokens, expected.tokens, atol=0, rtol=0)
    other = m.encode_slow(img, pr, w[:, 1 - lag : 1 - lag + HO])  # the other alignment differs (the test can fail)
    assert (other.tokens - slow.tokens).abs().max() > 1e-4


@torch.no_grad()
@pytest.mark.parametrize("rows", [[16], [3, 1, 1, 4, 7], [1] * 16])
def test_incremental_forward_equals_the_full_forward_at_every_position(rows: list[int]) -> None:
    """The denoiser's cached mode (rows pos .. pos + r - 1 against the cached K/V of the earlier rows)
    gives the rows of the one-shot call, at every DDIM step the cache was made for."""
    m = _model()
    img, pr, w, x, _ = _inputs()
    slow = m.encode_slow(img, pr)
    fast = m.encode_fast(w)
    cache = m.new_cache(slow, [84, 40])
    for step, k in zip(cache.steps, (84, 40)):
        kk = torch.full((3,), k)
        full = m.denoise(x, kk, slow, fast)
        pos, outs = 0, []
        for r in rows:
            outs.append(m.denoise(x[:, pos : pos + r], kk, slow, fast[:, pos : pos + r], step, pos))
            pos += r
        torch.testing.assert_close(torch.cat(outs, dim=1), full, atol=1e-5, rtol=0)
        assert (full[:, 1:] - full[:, :1]).abs().max() > 1e-3  # the rows differ: a misplaced row would fail


@torch.no_grad()
def test_incremental_forward_recomputes_rows_from_a_position_whose_inputs_changed() -> None:
    m = _model()
    img, pr, w, x, _ = _inputs()
    kk = torch.full((3,), 40)
    slow = m.encode_slow(img, pr)
    fast = m.encode_fast(w)
    step = m.new_cache(slow, [40]).steps[0]
    m.denoise(x[:, :9], kk, slow, fast[:, :9], step, 0)
    w2, x2 = w.clone(), x.clone()
    w2[:, 6:] += 2.0
    x2[:, 6:] -= 1.0
    fast2 = m.encode_fast(w2)
    # the GRU continues from the token of row 5 (its hidden state) over the changed rows only
    torch.testing.assert_close(m.encode_fast(w2[:, 6:], state=fast[:, 5]), fast2[:, 6:], atol=1e-5, rtol=0)
    out = m.denoise(x2[:, 6:12], kk, slow, fast2[:, 6:12], step, 6)
    expected = m.denoise(x2, kk, slow, fast2)[:, 6:12]
    torch.testing.assert_close(out, expected, atol=1e-5, rtol=0)
    assert (expected - m.denoise(x, kk, slow, fast)[:, 6:12]).abs().max() > 1e-3
    with pytest.raises(ValueError, match="rows \\[0, 12\\) are cached, got position 13"):
        m.denoise(x2[:, 13:14], kk, slow, fast2[:, 13:14], step, 13)
    with pytest.raises(ValueError, match="a position needs a cache"):
        m.denoise(x2[:, 3:5], kk, slow, fast2[:, 3:5], None, 3)
    with pytest.raises(ValueError, match="no incremental mode"):
        _model(denoiser="unet", force_input="none").new_cache(slow, [40])
