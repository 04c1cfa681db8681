import numpy as np
import pytest
import torch

from irdp_data.errors import ConfigError
from irdp_model.diffusion import DiffusionConfig, NoiseSchedule, ddim_sample
from irdp_model.normalizer import Normalizer


def test_squared_cosine_schedule_shape() -> None:
    abar = NoiseSchedule(DiffusionConfig()).alphas_cumprod
    assert abar.shape == (100,)
    assert bool((abar[1:] < abar[:-1]).all())
    assert 0.99 < float(abar[0]) < 1.0 and float(abar[-1]) < 1e-3
    assert NoiseSchedule(DiffusionConfig(inference_steps=8)).timesteps() == [84, 72, 60, 48, 36, 24, 12, 0]


@pytest.mark.parametrize("prediction", ["v", "eps", "sample"])
def test_ddim_with_an_oracle_recovers_the_clean_sample(prediction: str) -> None:
    # a denoiser that knows x0 outputs exactly its parameterisation's target; eta = 0 DDIM must land on x0
    sched = NoiseSchedule(DiffusionConfig(prediction=prediction, inference_steps=10))
    g = torch.Generator().manual_seed(0)
    x0 = torch.rand((3, 16, 7), generator=g) * 1.8 - 0.9
    noise = torch.randn((3, 16, 7), generator=g)

    def oracle(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        a = sched.alphas_cumprod[k].view(-1, 1, 1)
        eps = (x - a.sqrt() * x0) / (1 - a).sqrt()
        return sched.target(x0, eps, k)

    out = ddim_sample(oracle, noise, sched)
    torch.testing.assert_close(out, x0, atol=2e-4, rtol=0)
    again = ddim_sample(oracle, noise, sched)
    assert torch.equal(out, again)  # eta = 0: deterministic


def test_training_target_matches_definitions() -> None:
    sched = NoiseSchedule(DiffusionConfig(prediction="v"))
    x0, eps, k = torch.randn(4, 5, 3), torch.randn(4, 5, 3), torch.tensor([0, 10, 50, 99])
    a = sched.alphas_cumprod[k].view(-1, 1, 1)
    torch.testing.assert_close(sched.add_noise(x0, eps, k), a.sqrt() * x0 + (1 - a).sqrt() * eps)
    torch.testing.assert_close(sched.target(x0, eps, k), a.sqrt() * eps - (1 - a).sqrt() * x0)


def test_diffusion_config_validation() -> None:
    with pytest.raises(ConfigError, match="inference_steps"):
        DiffusionConfig(inference_steps=0)


def test_normalizer_round_trip_and_range() -> None:
    rng = np.random.default_rng(0)
    data = rng.normal(size=(200, 4)).astype(np.float32) * [1, 10, 1000, 0]
    data[:, 3] = 5.0  # a constant dimension is centred, not blown up
    norm = Normalizer({"action": (data.min(0), data.max(0))})
    x = torch.from_numpy(data)
    y = norm.normalize("action", x)
    assert float(y[:, :3].min()) == pytest.approx(-1.0, abs=1e-6) and float(y[:, :3].max()) == pytest.approx(
        1.0, abs=1e-6
    )
    assert float(y[:, 3].abs().max()) == 0.0
    torch.testing.assert_close(norm.unnormalize("action", y), x, rtol=1e-5, atol=1e-4)
    again = Normalizer.from_json(norm.to_json())
    assert torch.equal(again.normalize("action", x), y)


def test_per_row_normalizer_slices_prefixes_and_decodes_constant_rows_to_their_value() -> None:
    rng = np.random.default_rng(1)
    chunks = (
        rng.normal(size=(300, 5, 2)).astype(np.float32) * np.arange(5, dtype=np.float32)[None, :, None]
    )  # row j spreads j
    chunks[:, 0] = 0.25  # a row that is always the same (the relative pose at "now")
    norm = Normalizer({"action": (chunks.min(0), chunks.max(0))})
    x = torch.from_numpy(chunks)
    y = norm.normalize("action", x)
    assert float(y[:, 1:].amin()) == pytest.approx(-1.0, abs=1e-6) and float(y[:, 1:].amax()) == pytest.approx(
        1.0, abs=1e-6
    )
    for j in range(1, 5):  # every row fills [-1, 1] by itself, however narrow its own spread
        assert float(y[:, j].amax() - y[:, j].amin()) == pytest.approx(2.0, abs=1e-5)
    torch.testing.assert_close(norm.normalize("action", x[:, :3]), y[:, :3])  # a prefix uses the first rows' stats
    out = torch.full((2, 3, 2), 0.7)  # whatever the network says about the constant row ...
    decoded = norm.unnormalize("action", out)
    torch.testing.assert_close(decoded[:, 0], torch.full((2, 2), 0.25))  # ... it decodes to its constant
    torch.testing.assert_close(norm.unnormalize("action", y), x, rtol=1e-5, atol=1e-4)
    again = Normalizer.from_json(norm.to_json())
    assert torch.equal(again.unnormalize("action", out), decoded)
