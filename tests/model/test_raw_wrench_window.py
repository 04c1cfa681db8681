"""WindowDataset reads the raw-rate wrench (window.raw_wrench_samples) of a --keep-raw-wrench dataset."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from irdp_data.cli import main
from irdp_data.errors import DatasetError
from irdp_data.raw_wrench import episode_raw_wrench
from irdp_data.store import open_dataset
from irdp_data.writers import RecordingWriter
from irdp_model.windows import WindowConfig, WindowDataset

T0 = 1_700_000_000_000_000_000


def _record(path: Path, seconds: float = 2.0) -> None:
    """1 kHz wrench whose Fx is the sample's stamp offset in ms (so a sample tells its time), 100 Hz pose."""
    with RecordingWriter(path, "mcap") as w:
        for k in range(int(seconds * 1000)):
            t = T0 + k * 1_000_000
            w.write_wrench("/ft", t, t + 500_000, [float(k), 0.0, 1.0, 0.0, 0.0, 0.0])
            if k % 10 == 0:
                w.write_pose("/tcp_pose", t, t + 700_000, [0.4, 0.001 * k, 0.2], [0.0, 0.0, 0.0, 1.0])


def test_window_raw_wrench(tmp_path: Path) -> None:
    rec = tmp_path / "fast.mcap"
    _record(rec)
    out = tmp_path / "ds.zarr"
    assert main(["ingest", str(rec), "--out", str(out), "--no-camera", "--no-progress", "--keep-raw-wrench"]) == 0
    cfg = WindowConfig(image_key="", horizon=4, n_obs_steps=2, raw_wrench_samples=25)
    wd = WindowDataset(out, cfg, augment=False)
    ds = open_dataset(out)
    stamps = ds.episode(0, ["timestamp"])["timestamp"]
    for window in (0, 5, len(wd) - 1):
        s = wd[window]
        raw, dt = s["wrench_raw"].numpy(), s["wrench_raw_dt_s"].numpy()
        assert raw.shape == (4, 25, 6) and dt.shape == (4, 25)
        rows = wd.wrench_rows[window]
        for j, row in enumerate(rows):
            t_row_ms = round((stamps[row] - T0 / 1e9) * 1000)
            # the 25 newest 1 kHz samples at or before the row (Fx = their ms), oldest first
            expected = np.clip(np.arange(t_row_ms - 24, t_row_ms + 1), episode_raw_wrench(ds, 0)[1][0, 0], None)
            np.testing.assert_allclose(raw[j, :, 0], expected, atol=1e-3)
            assert np.all(dt[j] <= 1e-6) and np.all(np.diff(dt[j]) >= 0)
    # a dataset without raw samples says what to do
    plain = tmp_path / "plain.zarr"
    assert main(["ingest", str(rec), "--out", str(plain), "--no-camera", "--no-progress"]) == 0
    with pytest.raises(DatasetError, match="--keep-raw-wrench"):
        WindowDataset(plain, cfg)
