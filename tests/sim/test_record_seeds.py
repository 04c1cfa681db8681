"""Any seed records: the stamps a seed's epoch gives stay inside ROS 2's int32 seconds."""

import pytest

from irdp_data.readers import open_recording
from pipelines.sim.env import make_env
from pipelines.sim.record import EPOCH_NS, SEED_SLOTS, SEED_SPACING_NS, episode_path, record_episode

_INT32_SECONDS_NS = 2**31 * 1_000_000_000


@pytest.mark.parametrize("seed", [1_000_000, 2**31 + 5])
def test_a_large_seed_records_with_valid_stamps(tmp_path, seed):
    env = make_env("box_flip", seed=0, image_size=(32, 32), camera_rate_hz=30)
    path = episode_path(tmp_path, "box_flip", seed, "mcap")
    record_episode(env, seed, path)
    with open_recording(path) as rec:
        assert EPOCH_NS <= rec.start_ns and rec.end_ns < _INT32_SECONDS_NS
        assert rec.metadata["irdp_sim"]["seed"] == str(seed)


def test_every_seed_slot_fits_in_int32_seconds():
    last_epoch_ns = EPOCH_NS + (SEED_SLOTS - 1) * SEED_SPACING_NS
    assert last_epoch_ns + SEED_SPACING_NS <= _INT32_SECONDS_NS  # an episode shorter than the spacing fits
