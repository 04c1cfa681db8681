"""Compare the wrench of the compensated (and uncompensated) dataset with the clean one, episode by
episode and row by row, and write the numbers as JSON (run.sh calls it).

    python results/sensor/compare.py CLEAN.zarr COMPENSATED.zarr UNCOMPENSATED.zarr --out wrench.json
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from irdp_data.compliance import StiffnessParams
from irdp_data.store import open_dataset

F_MIN_N = StiffnessParams().f_min_n  # below it ACP puts the virtual target on the TCP


def _abs_errors(clean_path: str, other_path: str) -> dict[str, np.ndarray]:
    """|other - clean| of wrench_tcp's force (N) and torque (N m) norms per row, over every episode."""
    clean, other = open_dataset(clean_path), open_dataset(other_path)
    if clean.n_episodes != other.n_episodes or not np.array_equal(clean.episode_lengths, other.episode_lengths):
        sys.exit(f"error: {other_path}: episodes or rows differ from {clean_path}; the same seeds are needed")
    force, torque = [], []
    for i in range(clean.n_episodes):
        a = clean.episode(i, ["wrench_tcp"])["wrench_tcp"]
        b = other.episode(i, ["wrench_tcp"])["wrench_tcp"]
        force.append(np.linalg.norm(b[:, :3] - a[:, :3], axis=1))
        torque.append(np.linalg.norm(b[:, 3:] - a[:, 3:], axis=1))
    return {"force_N": np.concatenate(force), "torque_Nm": np.concatenate(torque)}


def _free_space(clean_path: str, other_path: str) -> dict[str, float]:
    """Where the clean force is below ACP's f_min (no contact): the median |F| the dataset stores there
    and how far its virtual target sits from the TCP (what an uncorrected sensor costs ACP)."""
    clean, other = open_dataset(clean_path), open_dataset(other_path)
    keys = ["wrench_tcp", "virtual_target", "tcp_pos"]
    force, vt_off = [], []
    for i in range(clean.n_episodes):
        free = np.linalg.norm(clean.episode(i, ["wrench_tcp"])["wrench_tcp"][:, :3], axis=1) < F_MIN_N
        rows = other.episode(i, keys)
        force.append(np.linalg.norm(rows["wrench_tcp"][free, :3], axis=1))
        vt_off.append(np.linalg.norm(rows["virtual_target"][free] - rows["tcp_pos"][free], axis=1))
    return {
        "free_space_rows": int(sum(len(f) for f in force)),
        "free_space_median_force_N": round(float(np.median(np.concatenate(force))), 4),
        "free_space_median_vt_offset_mm": round(1000 * float(np.median(np.concatenate(vt_off))), 2),
    }


def _summary(errors: dict[str, np.ndarray]) -> dict[str, float]:
    out: dict[str, float] = {"rows": int(len(errors["force_N"]))}
    for name, err in errors.items():
        out[f"max_{name}"] = round(float(err.max()), 4)
        out[f"median_{name}"] = round(float(np.median(err)), 4)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clean")
    ap.add_argument("others", nargs="+", help="datasets of the same seeds to compare with the clean one")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    res = {args.clean: _free_space(args.clean, args.clean)}
    res |= {path: _summary(_abs_errors(args.clean, path)) | _free_space(args.clean, path) for path in args.others}
    with open(args.out, "w") as f:
        json.dump(res, f, indent=1)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
