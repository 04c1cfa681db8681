"""Calibration files that show a policy deployed through the biased sensor a chosen offset.

python results/sensor/shift_files.py WORK      (after run.sh's compare and control stages)

The compensated dataset's wrench_tcp is the clean one plus a constant r = (r_F, r_T) (TCP frame,
the tare's leftover). Through the biased sensor, a calibration with the sensor's true tool weight
and mount and the bias b_true - from_tcp(w) shows the policy the clean wrench plus w. This writes
    WORK/ft_shift_force.yaml    w = (0, r_T): for the compensated policy only the force differs from training (by -r_F)
    WORK/ft_shift_torque.yaml   w = (r_F, 0): only the torque differs from training (by -r_T)
    WORK/ft_shift_reverse.yaml  w = -r: the clean policy shifted as the compensated one is on the clean sensor
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import yaml

from irdp_data.ft_calibration import from_tcp, mount_from_offset
from irdp_data.ft_file import read_ft_file
from irdp_data.store import open_dataset


def residual(work: Path) -> np.ndarray:
    """(6,) the median of compensated - clean wrench_tcp over every row."""
    clean, comp = (
        np.asarray(open_dataset(work / "data" / f"{n}.zarr").arrays["wrench_tcp"][:]) for n in ("clean", "compensated")
    )
    return np.median(comp.astype(np.float64) - clean, axis=0)


def normalised_gap(work: Path) -> float:
    """The largest |difference| of the clean and compensated training wrench after each training
    run's own normaliser (runs/NAME/last/normalizer.json): what the two policies were fed."""
    import torch

    from irdp_model.normalizer import Normalizer

    fed = []
    for name in ("clean", "compensated"):
        norm = Normalizer.from_json(json.loads((work / "runs" / name / "last" / "normalizer.json").read_text()))
        w = np.asarray(open_dataset(work / "data" / f"{name}.zarr").arrays["wrench_tcp"][:])
        fed.append(norm.normalize("wrench", torch.from_numpy(w)).numpy())
    return float(np.abs(fed[1] - fed[0]).max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work", type=Path)
    work = ap.parse_args().work
    truth = read_ft_file(work / "ft_truth.yaml")
    mount = mount_from_offset(truth["sensor_offset"])
    r = residual(work)
    shown = {"force": np.r_[np.zeros(3), r[3:]], "torque": np.r_[r[:3], np.zeros(3)], "reverse": -r}
    for name, w in shown.items():
        bias = np.asarray(truth["ft_calibration"]["bias"], np.float64) - from_tcp(w[None], mount)[0]
        cal = {**truth["ft_calibration"], "bias": np.round(bias, 7).tolist()}
        doc = {
            "ft_calibration": cal,
            "sensor_offset": list(truth["sensor_offset"]),
            "shown_offset": w.round(6).tolist(),
        }
        (work / f"ft_shift_{name}.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
    out = {"residual_compensated_minus_clean": r.round(6).tolist(), "normalised_wrench_max_diff": normalised_gap(work)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
