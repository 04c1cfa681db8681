"""irdp-probe: how a trained policy answers force, teacher-forced on a dataset's contact windows.

    irdp-probe --checkpoint runs/flip/last --data flip.zarr --out probe/flip

The dataset's episodes are fed to the policy's own closed-loop runner row by row (image, pose and
wrench as stored: teacher forcing, the policy's targets are not executed). At contact steps
(|F| > f_min, the dataset's ACP threshold) it measures:
- the force response: the runner is forked just before the step and given the same row with
  --delta-n newtons more along the contact normal n = F/|F|; the change of the next commanded
  target along n, per newton (positive: backing off, with the force). Beside it the dataset's
  compliance 1/k_adp (how far a controller of stiffness k_adp yields per newton) and the teacher's
  own response: the least-squares slope of its recorded next displacement along n against |F|;
- the share of first-layer attention on force tokens at contact and in free space (transformer
  models: a pass with the attention recorded);
- the effect of removing the wrench: a pass with every wrench row zeroed, the shift of the next
  target along n and its length.
Prints a table on stdout and writes OUT/probe.json and OUT/probe.png.
"""

from __future__ import annotations

import argparse
import copy
import logging
import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from irdp_data.errors import ConfigError

__all__ = ["ProbeConfig", "probe", "fork_runner", "build_parser", "main"]

HELP = "measure how a checkpoint's next target answers force on a dataset's contact windows"
log = logging.getLogger("pipelines.probe")  # by name: run as __main__ too


@dataclass
class ProbeConfig:
    """One probe (the flags of irdp-probe are these fields)."""

    delta_n: float = 1.0  # newtons added along the contact normal for the force response
    f_min_n: float | None = None  # contact threshold on |F| in N (none: the dataset's ACP f_min)
    max_episodes: int = 8  # episodes probed, spread evenly over the dataset
    max_windows: int = 200  # contact steps forked for the force response, spread evenly over those episodes
    seed: int = 0  # the runner's noise seed at each episode's reset

    def __post_init__(self) -> None:
        if not (np.isfinite(self.delta_n) and self.delta_n > 0):
            raise ConfigError(f"--delta-n: expected > 0, got {self.delta_n}")
        if self.f_min_n is not None and not self.f_min_n >= 0:
            raise ConfigError(f"--f-min-n: expected >= 0, got {self.f_min_n}")
        if self.max_episodes < 1 or self.max_windows < 1:
            raise ConfigError(
                f"--max-episodes / --max-windows: expected >= 1, got {self.max_episodes} / {self.max_windows}"
            )


def fork_runner(runner: Any) -> Any:
    """A copy of a runner's episode state (history, chunk, noise generator) sharing its policy's weights."""
    import torch

    memo: dict[int, Any] = {id(runner.policy): runner.policy}
    for value in (*vars(runner).values(), *vars(runner.policy).values()):
        if isinstance(value, torch.nn.Module):
            for m in value.modules():
                memo[id(m)] = m
            for t in (*value.parameters(), *value.buffers()):
                memo[id(t)] = t
    return copy.deepcopy(runner, memo)


def _rows(ep: dict[str, np.ndarray], key: str, use_images: bool, zero_wrench: bool = False) -> list[Any]:
    from irdp_model.inference import ObsRow

    wrench = np.zeros_like(ep[key]) if zero_wrench else ep[key]
    return [
        ObsRow(ep["camera0_rgb"][t] if use_images else None, ep["tcp_pos"][t], ep["tcp_quat"][t], wrench[t])
        for t in range(len(ep["tcp_pos"]))
    ]


def _pushed(row: Any, ep: dict[str, np.ndarray], t: int, key: str, delta_n: float) -> Any:
    """The row with delta_n newtons more along the world contact normal, in the policy's wrench frame."""
    from scipy.spatial.transform import Rotation

    f = ep["wrench_world"][t, :3].astype(np.float64)
    n = f / np.linalg.norm(f)
    if key == "wrench_tcp":  # stored quaternion: world from TCP
        n = Rotation.from_quat(ep["tcp_quat"][t]).inv().apply(n)
    w = np.array(row.wrench, np.float64, copy=True)
    w[:3] += delta_n * n
    return replace(row, wrench=w)


def _episode_pass(runner: Any, rows: list[Any], seed: int, fork_at: set[int], push: Any) -> tuple[np.ndarray, dict]:
    """Next targets (n, 3) of a teacher-forced pass, and {step: pushed next target} of the forks."""
    runner.reset(seed)
    targets, pushed = [], {}
    for t, row in enumerate(rows):
        if t in fork_at:
            pushed[t] = np.asarray(fork_runner(runner).act(push(t, row)).pos_m, np.float64)
        targets.append(np.asarray(runner.act(row).pos_m, np.float64))
    return np.asarray(targets), pushed


def _attention_pass(policy: Any, inference: Any, rows: list[Any], seed: int) -> np.ndarray | None:
    """(n,) force-token share of the first layer's attention behind each step's target; None without attention."""
    from irdp_model.inference import make_runner

    if not policy.model.attention_modules():
        return None
    runner = make_runner(policy, replace(inference, record_attention=True))
    runner.reset(seed)
    share = []
    for row in rows:  # a receding runner records at refreshes only: a step gets its chunk's share
        runner.act(row)
        share.append(runner.attention[-1].force)
    return np.array(share)


def _contact_steps(ep: dict[str, np.ndarray], f_min_n: float) -> np.ndarray:
    """Contact steps with a next step in the episode (the teacher's next displacement exists)."""
    f = np.linalg.norm(ep["wrench_world"][:, :3].astype(np.float64), axis=1)
    return np.flatnonzero(f[:-1] > f_min_n)


def _spread(items: np.ndarray, n: int) -> np.ndarray:
    """At most n of `items`, evenly spread (first and last included)."""
    if n <= 0 or len(items) == 0:
        return items[:0]
    return items[np.unique(np.linspace(0, len(items) - 1, min(n, len(items))).round().astype(int))]


def _probe_episode(
    policy: Any, runner: Any, inference: Any, ep: dict, cfg: ProbeConfig, f_min: float, budget: int
) -> dict:
    """Every measurement of one episode (arrays over its contact steps)."""
    w = policy.config.window
    contact = _contact_steps(ep, f_min)
    forked = _spread(contact, budget)
    rows = _rows(ep, w.wrench_key, w.use_images)
    base, pushed = _episode_pass(
        runner, rows, cfg.seed, set(forked.tolist()), lambda t, r: _pushed(r, ep, t, w.wrench_key, cfg.delta_n)
    )
    zeroed, _ = _episode_pass(runner, _rows(ep, w.wrench_key, w.use_images, zero_wrench=True), cfg.seed, set(), None)
    f = ep["wrench_world"][:, :3].astype(np.float64)
    n = f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)
    pos = ep["tcp_pos"].astype(np.float64)
    attention = _attention_pass(policy, inference, rows, cfg.seed)
    free = np.setdiff1d(np.arange(len(rows)), contact)
    return {
        "response_m_per_n": np.array([(pushed[t] - base[t]) @ n[t] / cfg.delta_n for t in forked]),
        "force_n": np.linalg.norm(f[contact], axis=1),
        "teacher_next_m": np.einsum("ij,ij->i", pos[contact + 1] - pos[contact], n[contact]),
        "compliance_m_per_n": 1.0 / ep["stiffness"][contact].astype(np.float64),
        "zeroed_along_n_m": np.einsum("ij,ij->i", zeroed[contact] - base[contact], n[contact]),
        "zeroed_norm_m": np.linalg.norm(zeroed[contact] - base[contact], axis=1),
        "attention_contact": attention[contact] if attention is not None else None,
        "attention_free": attention[free] if attention is not None else None,
    }


def _pooled(parts: list[dict], key: str) -> np.ndarray | None:
    vals = [p[key] for p in parts if p[key] is not None]
    return np.concatenate(vals) if vals else None


def probe(checkpoint: str | Path, data: str | Path, cfg: ProbeConfig, device: str = "cpu") -> dict[str, Any]:
    """The probe's numbers (what probe.json holds)."""
    from irdp_data.store import open_dataset
    from irdp_model.inference import InferenceConfig, make_runner
    from irdp_model.policy import Policy
    from viewer.dataset_view import stiffness_params_from_attrs

    policy = Policy.load(checkpoint, device)
    ds = open_dataset(data)
    f_min = cfg.f_min_n if cfg.f_min_n is not None else stiffness_params_from_attrs(ds.attrs).f_min_n
    inference = InferenceConfig(seed=cfg.seed)
    runner = make_runner(policy, inference)
    picked = _spread(np.arange(ds.n_episodes), cfg.max_episodes)
    parts, budget = [], cfg.max_windows
    for k, e in enumerate(picked):
        share = -(-budget // (len(picked) - k))  # the windows left, spread over the episodes left
        parts.append(_probe_episode(policy, runner, inference, ds.episode(int(e)), cfg, f_min, share))
        budget -= len(parts[-1]["response_m_per_n"])
        log.info("episode %d: %d contact steps", e, len(parts[-1]["force_n"]))
    pooled = {key: _pooled(parts, key) for key in parts[0]}
    if pooled["force_n"] is None or len(pooled["force_n"]) == 0:
        raise ConfigError(f"{data}: no contact step with |F| > {f_min:g} N in the probed episodes")
    from pipelines.probe_report import summarize

    return summarize(
        pooled,
        {
            "checkpoint": str(checkpoint),
            "data": str(data),
            "f_min_n": f_min,
            "episodes": picked.tolist(),
            "variant": policy.config.variant,
            "delta_n": cfg.delta_n,
            "loop": runner.loop,
        },
    )


def build_parser() -> argparse.ArgumentParser:
    from irdp_data.config import add_config_flags, add_config_options

    p = argparse.ArgumentParser(
        prog="irdp-probe", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--checkpoint", required=True, help="checkpoint folder (e.g. runs/flip/last)")
    p.add_argument("--data", required=True, type=Path, help="a dataset with contact (its training data, or another)")
    p.add_argument(
        "--out", type=Path, default=Path("probe"), help="output folder for probe.json and probe.png (default: probe)"
    )
    add_config_options(p, "ProbeConfig's fields")
    add_config_flags(p, ProbeConfig)
    p.add_argument("--threads", type=int, default=0, help="torch threads (default 0: torch's default)")
    return p


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    args = build_parser().parse_args(argv)

    def body() -> int:
        from irdp_data.config import config_from_args
        from pipelines.probe_report import table, write_outputs

        cfg = config_from_args(ProbeConfig, args)
        if args.threads > 0:
            import torch

            torch.set_num_threads(args.threads)
        configure_logging(prefix="irdp-probe: ", packages=["pipelines", "irdp_model"])
        result = probe(args.checkpoint, args.data, cfg)
        paths = write_outputs(result, args.out)
        print(table(result))
        print(f"wrote {', '.join(str(p) for p in paths)}")
        return 0

    from irdp_data.cli_runner import configure_logging, guarded

    return guarded(body)


if __name__ == "__main__":
    sys.exit(main())
