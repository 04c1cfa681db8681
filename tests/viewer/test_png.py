"""`irdp-data viz DATASET --png`: a readable, non-trivial PNG, written without a viewer or an .rrd."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from viewer_data import viz


def test_png_is_written_and_shows_plots(helix_dataset: tuple[Path, list], tmp_path: Path) -> None:
    out = tmp_path / "plots" / "ep0.png"
    assert viz(str(helix_dataset[0]), "--episode", "0", "--png", str(out)) == 0
    img = cv2.imread(str(out), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[0] >= 800 and img.shape[1] >= 1200
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 200  # lines, text, a colour map: not a blank canvas
    assert (img.min(axis=2) < 128).mean() > 0.01  # dark ink covers a real share of the page
    assert list(tmp_path.glob("*.rrd")) == []  # --png alone neither saves a recording nor spawns a viewer


def test_png_refuses_a_raw_recording(tmp_path: Path) -> None:
    fake = tmp_path / "demo.mcap"
    fake.write_bytes(b"not used")
    assert viz(str(fake), "--png", str(tmp_path / "x.png")) == 2
    assert not (tmp_path / "x.png").exists()
