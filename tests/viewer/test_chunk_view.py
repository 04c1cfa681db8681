"""`viz --chunks`: the loader's action chunks, mapped back to world, lie on the recorded path and targets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from viewer_data import viz

from viewer import entities as ent
from viewer.rrd import read_rrd


def test_chunks_land_on_the_recorded_path(helix_dataset: tuple[Path, list], tmp_path: Path) -> None:
    path, episodes = helix_dataset
    out = tmp_path / "chunks.rrd"
    horizon, n_obs = 8, 2  # n_obs_steps is the loader's default
    assert viz(str(path), "--episode", "1", "--chunks", "--horizon", str(horizon), "--save", str(out)) == 0
    data = read_rrd(out)
    ep = episodes[1]
    n = len(ep["timestamp"])
    strips = data[ent.ACTION_CHUNK_TCP].temporal["LineStrips3D:strips"]
    targets = data[ent.ACTION_CHUNK_TARGET].temporal["Points3D:positions"]
    assert strips.n_rows == targets.n_rows == n
    np.testing.assert_array_equal(strips.times[ent.STEP], np.arange(n))
    for t in (0, 1, n // 2, n - 3, n - 1):  # the edges repeat the first / last row (padding)
        rows = np.clip(np.arange(t - n_obs + 1, t - n_obs + 1 + horizon), 0, n - 1)
        np.testing.assert_allclose(strips.values[t], ep["tcp_pos"][rows], atol=2e-6, err_msg=f"step {t}")
        np.testing.assert_allclose(targets.values[t], ep["virtual_target"][rows], atol=2e-6, err_msg=f"step {t}")
