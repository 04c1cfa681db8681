"""Training windows over an irdp Zarr dataset (paper Sec. III-B, III-C).

For a window whose last observed step is t (10 Hz grid rows, inside one episode):
- slow observation: images and proprioception at t-h_o+1 .. t;
- fast observation F_t: one wrench row per action row; action row j (the pose at step j) is paired
  with the wrench at step j - `fast_lag_steps` (1: the newest reading when the target for step j
  is commanded, at step j - 1);
- augmented action chunk a_aug over the same indices: [pose action, aux], the pose action being
  the TCP pose (the controller's target in kinesthetic teaching) relative to the TCP pose at t,
  aux being [x_vt (3, same frame as the action), k_adp (1)] for VRR, the wrench (6) for force
  prediction, or nothing.
Indices outside the episode repeat the edge frame (diffusion_policy's padding).

Low-dimensional arrays are small and loaded into memory once; images are read lazily per window
(one frame per Zarr chunk, so a window reads exactly its h_o frames). Randomness (crop, colour
jitter) comes from a per-sample seed that the sampler hands out with the index, so batches do not
depend on the number of workers and training resumes bit for bit.

The same functions build model inputs from raw observations at inference (`make_proprio`,
`image_transform`), so training and deployment cannot drift apart.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import torch

from irdp_data.errors import ConfigError, DatasetError
from irdp_data.selection import Selection, refuse_mixed_tasks, select_episodes
from irdp_data.store import open_dataset
from irdp_model.actions import point_to_relative, pose_vector, rotation_dim, to_relative

__all__ = [
    "WindowConfig",
    "action_layout",
    "action_dim",
    "proprio_dim",
    "network_shape",
    "split_episodes",
    "training_episodes",
    "make_proprio",
    "make_actions",
    "image_transform",
    "WindowDataset",
    "WindowBatchSampler",
    "collate",
]

_LOWDIM_KEYS = ("tcp_pos", "tcp_quat", "wrench_tcp", "wrench_world", "stiffness", "virtual_target")


@dataclass
class WindowConfig:
    """How windows are cut and shaped; stored in every checkpoint so inference matches training."""

    horizon: int = 16  # h_a: steps in an action chunk (10 Hz rows); the paper's public config uses 16
    n_obs_steps: int = 2  # h_o: slow observation steps (images, proprioception)
    rotation: Literal["euler", "6d"] = "euler"  # rotation representation of pose actions
    relative_actions: bool = True  # actions relative to the TCP pose at t (UMI); False: world poses
    aux_target: Literal["none", "force", "virtual_target"] = "virtual_target"  # appended to a_aug
    wrench_key: Literal["wrench_tcp", "wrench_world"] = "wrench_tcp"  # fast observation (sensor frame)
    # Steps between a fast wrench row and the action row it conditions. The actions are recorded
    # poses, so the target for step j is sent at step j - 1, when the wrench of step j is not
    # measured yet: 1 keeps training causal in the way a controller runs. 0 pairs each action with
    # the wrench at its own step (right when actions are logged commands rather than poses).
    fast_lag_steps: int = 1
    image_key: str = "camera0_rgb"  # camera array; "" trains without images
    image_hw: tuple[int, int] = (72, 72)  # frames are resized to this first (the sim records 96x96)
    crop_hw: tuple[int, int] = (64, 64)  # random crop at training, centre crop at inference
    color_jitter: float = 0.2  # brightness / contrast / saturation strength; 0 disables
    val_fraction: float = 0.1  # share of episodes held out for validation
    # >0: samples also hold "wrench_raw" (h_a, K, 6), the K newest raw-rate wrench samples (TCP
    # frame, `--keep-raw-wrench`) stamped at or before each fast row's time, and "wrench_raw_dt_s"
    # (h_a, K), their age [s] relative to that time (padded by repeating the episode's first sample).
    raw_wrench_samples: int = 0

    def __post_init__(self) -> None:
        if self.horizon < 1 or not 1 <= self.n_obs_steps <= self.horizon:
            raise ConfigError(
                f"window: expected 1 <= n_obs_steps <= horizon, got n_obs_steps={self.n_obs_steps}, horizon={self.horizon}"
            )
        if any(c > i or c < 8 for c, i in zip(self.crop_hw, self.image_hw)):
            raise ConfigError(
                f"window.crop_hw: expected 8 <= crop <= image_hw {list(self.image_hw)}, got {list(self.crop_hw)}"
            )
        if not 0 <= self.fast_lag_steps <= self.horizon - self.n_obs_steps:
            raise ConfigError(
                f"window.fast_lag_steps: expected 0 <= x <= horizon - n_obs_steps = {self.horizon - self.n_obs_steps}, got {self.fast_lag_steps}"
            )
        if not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError(f"window.val_fraction: expected 0 <= x < 1, got {self.val_fraction}")
        if not 0.0 <= self.color_jitter < 1.0:
            raise ConfigError(f"window.color_jitter: expected 0 <= x < 1, got {self.color_jitter}")

    @property
    def use_images(self) -> bool:
        return bool(self.image_key)


def action_layout(cfg: WindowConfig) -> dict[str, slice]:
    """Where each part sits in the augmented action vector."""
    pose = 3 + rotation_dim(cfg.rotation)
    layout = {"pose": slice(0, pose)}
    if cfg.aux_target == "virtual_target":
        layout["virtual_target"] = slice(pose, pose + 3)
        layout["stiffness"] = slice(pose + 3, pose + 4)
    elif cfg.aux_target == "force":
        layout["force"] = slice(pose, pose + 6)
    return layout


def action_dim(cfg: WindowConfig) -> int:
    return max(s.stop for s in action_layout(cfg).values())


def proprio_dim(cfg: WindowConfig) -> int:
    # relative mode adds the absolute position: the relative pose at t is the identity by construction
    return 3 + rotation_dim(cfg.rotation) + (3 if cfg.relative_actions else 0)


def network_shape(cfg: WindowConfig) -> dict[str, Any]:
    """The window's sizes a method's network is built with (keyword arguments of its constructor)."""
    return {
        "action_dim": action_dim(cfg),
        "proprio_dim": proprio_dim(cfg),
        "horizon": cfg.horizon,
        "n_obs_steps": cfg.n_obs_steps,
        "use_images": cfg.use_images,
        "fast_lag_steps": cfg.fast_lag_steps,
    }


def split_episodes(n_episodes: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Episode-level split (windows of one episode never straddle train and validation)."""
    if n_episodes < 1:
        raise DatasetError("dataset has no episodes")
    n_val = int(round(val_fraction * n_episodes))
    if val_fraction > 0 and n_episodes >= 2:
        n_val = min(max(n_val, 1), n_episodes - 1)
    else:
        n_val = 0
    order = np.random.default_rng(seed).permutation(n_episodes)
    return sorted(order[n_val:].tolist()), sorted(order[:n_val].tolist())


def training_episodes(path: str | Path, selection: Selection, any_task: bool = False) -> list[int]:
    """The dataset's episodes a run trains and validates on: the selection, refused when it holds
    several tasks (an unconditioned policy would average them) unless `any_task`."""
    ds = open_dataset(path)
    episodes = ds.attrs.get("episodes", [])[: ds.n_episodes]
    chosen = select_episodes(episodes, selection)
    if not chosen:
        raise DatasetError(f"{path}: no episode matches the selection ({selection.describe()})")
    if not any_task:
        refuse_mixed_tasks(episodes, chosen, str(path))
    return chosen


# --------------------------------------------------------------------------------------------
# Pure feature builders, shared by the dataset and by inference


def make_proprio(tcp_pos_m: np.ndarray, tcp_quat_xyzw: np.ndarray, cfg: WindowConfig) -> np.ndarray:
    """(n, h_o, 3) + (n, h_o, 4) observed TCP poses -> (n, h_o, P) proprioception; reference = last step."""
    n, h_o = tcp_pos_m.shape[:2]
    if not cfg.relative_actions:
        return pose_vector(tcp_pos_m.reshape(-1, 3), tcp_quat_xyzw.reshape(-1, 4), cfg.rotation).reshape(n, h_o, -1)
    rel = np.stack(
        [
            to_relative(tcp_pos_m[i], tcp_quat_xyzw[i], tcp_pos_m[i, -1], tcp_quat_xyzw[i, -1], cfg.rotation)
            for i in range(n)
        ]
    )
    return np.concatenate([rel, tcp_pos_m], axis=-1)


def make_actions(
    tcp_pos_m: np.ndarray,
    tcp_quat_xyzw: np.ndarray,
    virtual_target_m: np.ndarray,
    stiffness_n_per_m: np.ndarray,
    wrench: np.ndarray,
    ref_pos_m: np.ndarray,
    ref_quat_xyzw: np.ndarray,
    cfg: WindowConfig,
) -> np.ndarray:
    """Augmented action chunks (n, h_a, A) from chunk rows (n, h_a, ...) and reference poses (n, 3) + (n, 4)."""
    n, h_a = tcp_pos_m.shape[:2]
    parts = []
    for i in range(n):
        if cfg.relative_actions:
            pose = to_relative(tcp_pos_m[i], tcp_quat_xyzw[i], ref_pos_m[i], ref_quat_xyzw[i], cfg.rotation)
        else:
            pose = pose_vector(tcp_pos_m[i], tcp_quat_xyzw[i], cfg.rotation)
        row = [pose]
        if cfg.aux_target == "virtual_target":
            vt = (
                point_to_relative(virtual_target_m[i], ref_pos_m[i], ref_quat_xyzw[i])
                if cfg.relative_actions
                else virtual_target_m[i]
            )
            row += [vt, stiffness_n_per_m[i].reshape(h_a, 1)]
        elif cfg.aux_target == "force":
            row.append(wrench[i])
        parts.append(np.concatenate(row, axis=-1))
    return np.stack(parts)


def _gray(x: torch.Tensor) -> torch.Tensor:
    return 0.299 * x[:, 0:1] + 0.587 * x[:, 1:2] + 0.114 * x[:, 2:3]


def image_transform(frames_uint8: np.ndarray, cfg: WindowConfig, rng: np.random.Generator | None) -> torch.Tensor:
    """(h_o, H, W, 3) uint8 RGB -> (h_o, 3, ch, cw) float32 in [0, 1].

    Resize to `image_hw`, then a random crop and colour jitter (one draw per sample, shared by its
    h_o frames so motion between them stays visible) when `rng` is given, else a centre crop.
    """
    h, w = cfg.image_hw
    ch, cw = cfg.crop_hw
    if frames_uint8.shape[1:3] != (h, w):
        frames_uint8 = np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_AREA) for f in frames_uint8])
    if rng is None:
        y0, x0 = (h - ch) // 2, (w - cw) // 2
    else:
        y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    x = torch.from_numpy(np.ascontiguousarray(frames_uint8[:, y0 : y0 + ch, x0 : x0 + cw])).permute(0, 3, 1, 2)
    x = x.float().div_(255.0)
    if rng is not None and cfg.color_jitter > 0:
        brightness, contrast, saturation = 1.0 + cfg.color_jitter * (2.0 * rng.random(3) - 1.0)
        x = x * float(brightness)
        mean = _gray(x).mean(dim=(1, 2, 3), keepdim=True)
        x = (x - mean) * float(contrast) + mean
        gray = _gray(x)
        x = ((x - gray) * float(saturation) + gray).clamp_(0.0, 1.0)
    return x


# --------------------------------------------------------------------------------------------
# The dataset


class WindowDataset(torch.utils.data.Dataset):
    """Windows of the given episodes; an item is `(window_index, aug_seed)` or a plain index.

    A plain index (or a seed of None) gives the deterministic view: centre crop, no jitter.
    """

    def __init__(
        self, path: str | Path, cfg: WindowConfig, episodes: Sequence[int] | None = None, augment: bool = True
    ) -> None:
        self.path = Path(path)
        self.cfg = cfg
        self.augment = augment
        ds = open_dataset(self.path)
        missing = [k for k in (*_LOWDIM_KEYS, *([cfg.image_key] if cfg.use_images else [])) if k not in ds.arrays]
        if missing:
            hint = " (a dataset without images trains with window.image_key: '')" if cfg.image_key in missing else ""
            raise DatasetError(f"{self.path}: missing arrays {missing} (have {ds.keys}){hint}")
        self.episodes = list(range(ds.n_episodes)) if episodes is None else list(episodes)
        if not self.episodes:
            raise DatasetError(f"{self.path}: no episodes selected")
        starts = np.concatenate([[0], ds.episode_ends[:-1]])
        rows_t, ep_start, ep_last = [], [], []
        for e in self.episodes:
            s, end = int(starts[e]), int(ds.episode_ends[e])
            rows_t.append(np.arange(s, end))
            ep_start.append(np.full(end - s, s))
            ep_last.append(np.full(end - s, end - 1))
        self.t_rows = np.concatenate(rows_t)
        start = np.concatenate(ep_start)[:, None]
        last = np.concatenate(ep_last)[:, None]
        h_o, h_a = cfg.n_obs_steps, cfg.horizon
        offsets = np.arange(h_a) - (h_o - 1)  # chunk rows t-h_o+1 .. t-h_o+h_a; the first h_o are observed
        self.chunk_rows = np.clip(self.t_rows[:, None] + offsets[None], start, last)
        self.wrench_rows = np.clip(self.chunk_rows - cfg.fast_lag_steps, start, last)
        n = ds.n_steps
        self._low = {k: np.asarray(ds.arrays[k][:n], dtype=np.float64) for k in _LOWDIM_KEYS}
        self._timestamps = np.asarray(ds.arrays["timestamp"][:n], dtype=np.float64)
        self._ds = ds if cfg.use_images else None
        self._pid = os.getpid()
        self.proprio, self.wrench, self.action = self._lowdim(np.arange(len(self.t_rows)))
        if cfg.raw_wrench_samples > 0:
            self._raw_t, self._raw_w, self._raw_end, self._raw_first = _raw_index(ds, self.episodes, n, self.path)

    def _lowdim(self, windows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cfg, low = self.cfg, self._low
        rows = self.chunk_rows[windows]
        obs = rows[:, : cfg.n_obs_steps]
        ref = obs[:, -1]
        proprio = make_proprio(low["tcp_pos"][obs], low["tcp_quat"][obs], cfg)
        wrench = low[cfg.wrench_key][self.wrench_rows[windows]]
        action = make_actions(
            low["tcp_pos"][rows],
            low["tcp_quat"][rows],
            low["virtual_target"][rows],
            low["stiffness"][rows],
            low[cfg.wrench_key][rows],
            low["tcp_pos"][ref],
            low["tcp_quat"][ref],
            cfg,
        )
        return proprio.astype(np.float32), wrench.astype(np.float32), action.astype(np.float32)

    def __len__(self) -> int:
        return len(self.t_rows)

    def _images(self, window: int, rng: np.random.Generator | None) -> torch.Tensor:
        if self._ds is None or self._pid != os.getpid():  # a worker process: its own handle
            self._ds, self._pid = open_dataset(self.path), os.getpid()
        rows = self.chunk_rows[window, : self.cfg.n_obs_steps]
        lo, hi = int(rows.min()), int(rows.max())
        frames = np.asarray(self._ds.arrays[self.cfg.image_key][lo : hi + 1])[rows - lo]
        return image_transform(frames, self.cfg, rng)

    def __getitem__(self, item: int | tuple[int, Sequence[int] | None]) -> dict[str, torch.Tensor]:
        window, seed = (item, None) if isinstance(item, (int, np.integer)) else item
        window = int(window)
        rng = np.random.default_rng(list(seed)) if (seed is not None and self.augment) else None
        sample = {
            "proprio": torch.from_numpy(self.proprio[window]),
            "wrench": torch.from_numpy(self.wrench[window]),
            "action": torch.from_numpy(self.action[window]),
        }
        if self.cfg.use_images:
            sample["images"] = self._images(window, rng)
        if self.cfg.raw_wrench_samples > 0:
            sample.update(self._raw(window))
        return sample

    def _raw(self, window: int) -> dict[str, torch.Tensor]:
        rows = self.wrench_rows[window]
        k = self.cfg.raw_wrench_samples
        idx = self._raw_end[rows][:, None] - k + np.arange(k)[None]  # the k newest at or before each row
        idx = np.maximum(idx, self._raw_first[rows][:, None])
        dt = self._raw_t[idx] - self._t_rows_s(rows)[:, None]
        return {
            "wrench_raw": torch.from_numpy(self._raw_w[idx]),
            "wrench_raw_dt_s": torch.from_numpy(dt.astype(np.float32)),
        }

    def _t_rows_s(self, rows: np.ndarray) -> np.ndarray:
        return self._timestamps[rows]

    def lowdim_stats(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """(min, max) over all windows, the normaliser's fit: per dimension for proprio and wrench,
        per chunk row and dimension for the action. Relative targets spread with the distance
        into the future (the next row moves millimetres, the last one centimetres); one range for
        all rows would leave the rows a closed loop executes a sliver of [-1, 1]."""
        per_dim = {k: a.reshape(-1, a.shape[-1]) for k, a in (("proprio", self.proprio), ("wrench", self.wrench))}
        return {
            **{k: (a.min(0), a.max(0)) for k, a in per_dim.items()},
            "action": (self.action.min(0), self.action.max(0)),
        }


def collate(samples: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([s[k] for s in samples]) for k in samples[0]}


def _raw_index(
    ds: object, episodes: list[int], n_rows: int, path: Path
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Raw samples of the episodes, concatenated, and per dataset row: one past the newest sample
    stamped at or before the row's time, and the episode's first sample."""
    from irdp_data.raw_wrench import episode_raw_wrench

    stamps = np.asarray(ds.arrays["timestamp"][:n_rows])
    end = np.zeros(n_rows, np.int64)
    first = np.zeros(n_rows, np.int64)
    ts, ws, offset = [], [], 0
    for e in episodes:
        got = episode_raw_wrench(ds, e)
        if got is None or len(got[0]) == 0:
            raise DatasetError(
                f"{path}: episode {e} has no raw-rate wrench (ingest with --keep-raw-wrench), needed by window.raw_wrench_samples"
            )
        t, w = got
        sl = ds.episode_slice(e)
        end[sl] = offset + np.maximum(np.searchsorted(t, stamps[sl], side="right"), 1)
        first[sl] = offset
        ts.append(t)
        ws.append(w.astype(np.float32))
        offset += len(t)
    return np.concatenate(ts), np.concatenate(ws), end, first


class WindowBatchSampler(torch.utils.data.Sampler):
    """Infinite, resumable batches of `(window, (seed, epoch, j))` items for one rank.

    Global step s is epoch s // steps_per_epoch; the epoch's permutation comes from (seed, epoch),
    so starting at `start_step` yields exactly what an uninterrupted run would have yielded. Each
    rank takes its contiguous share of the global batch (DDP).
    """

    def __init__(
        self, n_windows: int, global_batch: int, seed: int, start_step: int = 0, rank: int = 0, world_size: int = 1
    ) -> None:
        if global_batch % world_size:
            raise ConfigError(
                f"train.batch_size: expected a multiple of the world size {world_size}, got {global_batch}"
            )
        self.n, self.batch, self.seed = n_windows, global_batch, seed
        self.start_step, self.rank, self.world = start_step, rank, world_size
        self.steps_per_epoch = max(1, n_windows // global_batch)

    def _epoch_order(self, epoch: int) -> np.ndarray:
        rng = np.random.default_rng([self.seed, epoch])
        reps = -(-self.batch // self.n)  # tiny datasets: repeat the permutation to fill a batch
        return np.concatenate([rng.permutation(self.n) for _ in range(reps)])

    def __iter__(self) -> Iterator[list[tuple[int, tuple[int, int, int]]]]:
        step = self.start_step
        per_rank = self.batch // self.world
        while True:
            epoch, pos = divmod(step, self.steps_per_epoch)
            order = self._epoch_order(epoch)
            j0 = pos * self.batch + self.rank * per_rank
            yield [(int(order[j]), (self.seed, epoch, j)) for j in range(j0, j0 + per_rank)]
            step += 1
