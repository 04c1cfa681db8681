"""Grid rows -> the contract's rows (physics) -> the episode, written in order as frames decode.

The wrench is corrected first (irdp_data/ft_calibration.py: the sign, then bias and tool gravity
in the sensor frame, then the move to the TCP), then rotated into world axes for ACP.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from irdp_data.ft_calibration import Correction
from irdp_data.ingest.decode import FrameDecoder
from irdp_data.ingest_config import IngestConfig
from irdp_data.sync import GridBatch, GridSync

if TYPE_CHECKING:  # the store (zarr) is imported when a dataset is written, not by `--help`
    from irdp_data.store import EpisodeWriter

__all__ = ["RowWriter", "contract_rows", "StartBias", "RestTrace", "AUTO_BIAS_SEARCH_S"]

AUTO_BIAS_SEARCH_S = 5.0  # --wrench-bias auto looks for its still stretch in this much of the start
AUTO_BIAS_SPAN_S = 1.0  # and averages its first second: the longer, the likelier a contact has begun


def contract_rows(
    batch: GridBatch, cfg: IngestConfig, wrench_frame: str, correction: Correction | None = None
) -> dict[str, np.ndarray]:
    """Grid rows -> contract rows: sign, sensor correction, TCP <-> world wrench, stiffness, virtual target."""
    from irdp_data.compliance import adaptive_stiffness, virtual_target
    from irdp_data.frames import wrench_tcp_to_world, wrench_world_to_tcp

    wrench = cfg.wrench_sign * batch.wrench
    if correction is not None and correction.active:
        wrench = correction.apply(wrench, batch.tcp_quat)
    if wrench_frame == "tcp":
        w_tcp, w_world = wrench, wrench_tcp_to_world(wrench, batch.tcp_quat)
    else:
        w_tcp, w_world = wrench_world_to_tcp(wrench, batch.tcp_quat), wrench
    k = adaptive_stiffness(w_world[:, :3], cfg.stiffness)
    return {
        "timestamp": batch.t_ns.astype(np.float64) * 1e-9,
        "tcp_pos": batch.tcp_pos,
        "tcp_quat": batch.tcp_quat,
        "wrench_tcp": w_tcp,
        "wrench_world": w_world,
        "stiffness": k,
        "virtual_target": virtual_target(batch.tcp_pos, w_world[:, :3], k),
    }


class StartBias:
    """`--wrench-bias auto`: the grid's first batches are held until the first still stretch in
    the first AUTO_BIAS_SEARCH_S is known; the mean reading over it (sign applied, less the tool's
    gravity where a calibration gives its mass) becomes the bias. The stretch is taken to be
    contact-free: the robot held in free space for a moment before the demonstration."""

    def __init__(self, cfg: IngestConfig, base: Correction, search_s: float = AUTO_BIAS_SEARCH_S) -> None:
        self.cfg = cfg
        self.base = base
        self.search_ns = round(search_s * 1e9)
        self.held: list[GridBatch] = []
        self.correction: Correction | None = None  # decided
        self.report: dict[str, object] = {}

    def push(self, batch: GridBatch) -> list[GridBatch]:
        """The batches that may be written now (with `self.correction`)."""
        if self.correction is not None:
            return [batch]
        self.held.append(batch)
        if batch.t_ns[-1] - self.held[0].t_ns[0] < self.search_ns:
            return []
        return self.finish()

    def finish(self) -> list[GridBatch]:
        if self.correction is None:
            self.correction = self._decide()
        held, self.held = self.held, []
        return held

    def _decide(self) -> Correction:
        from irdp_data.ft_calibration import compensate, sensor_rotations
        from irdp_data.rest_force import still_mask, still_runs

        t = np.concatenate([b.t_ns for b in self.held])
        quat = np.concatenate([b.tcp_quat for b in self.held])
        wrench = self.cfg.wrench_sign * np.concatenate([b.wrench for b in self.held])
        in_search = t - t[0] < self.search_ns
        runs = still_runs(still_mask(t, np.concatenate([b.tcp_pos for b in self.held]), quat) & in_search)
        if not runs:
            self.report = {"bias": None, "why": f"no still stretch of 0.5 s in the first {self.search_ns / 1e9:g} s"}
            return self.base
        a, b = runs[0]
        b = a + int(np.searchsorted(t[a:b], t[a] + round(AUTO_BIAS_SPAN_S * 1e9), side="right"))
        cal = self.base.with_bias(np.zeros(6)).calibration
        seen = compensate(wrench[a:b], sensor_rotations(quat[a:b], self.base.mount), cal)
        bias = seen.mean(axis=0)
        spread = float(np.ptp(np.linalg.norm(seen[:, :3] - bias[:3], axis=1)))  # a contact beginning shows here
        self.report = {
            "bias": [round(float(v), 6) for v in bias],
            "t_start_ns": int(t[a]),
            "seconds": (t[b - 1] - t[a]) / 1e9,
            "force_spread_n": round(spread, 4),
        }
        return self.base.with_bias(bias)


class RestTrace:
    """What the force-at-rest check needs of the written rows: stamps, pose, |F| before and after correction."""

    def __init__(self) -> None:
        self.parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def add(self, batch: GridBatch, raw_force: np.ndarray, force: np.ndarray) -> None:
        self.parts.append((batch.t_ns, batch.tcp_pos, batch.tcp_quat, raw_force, force))

    def arrays(self) -> tuple[np.ndarray, ...]:
        return tuple(np.concatenate(col) for col in zip(*self.parts))


class RowWriter:
    """Takes the grid's ready batches, hands their new frames to the decoder, and appends the
    batches to the episode in order, each once its frames are decoded."""

    def __init__(
        self,
        sync: GridSync,
        decoder: FrameDecoder | None,
        cfg: IngestConfig,
        wrench_frame: str,
        correction: Correction | None = None,
    ) -> None:
        self.sync = sync
        self.decoder = decoder
        self.cfg = cfg
        self.wrench_frame = wrench_frame
        self.correction = correction or Correction()
        self.start_bias = StartBias(cfg, self.correction) if cfg.wrench_bias == "auto" else None
        self.waiting: deque[GridBatch] = deque()  # grid batches whose frames are still being decoded
        self.rest = RestTrace()

    def drain(self, ep: EpisodeWriter, final: bool = False) -> None:
        """Append what is ready; `final` waits for every decode (the end of the recording)."""
        decoder = self.decoder
        while (batch := self.sync.pop_ready()) is not None:
            if decoder is not None:
                for fid, msg in batch.new_frames.items():
                    decoder.submit(fid, msg)
                batch.new_frames = {}
            self.waiting.extend(self.start_bias.push(batch) if self.start_bias else [batch])
        if final and self.start_bias:
            self.waiting.extend(self.start_bias.finish())
        # Write in order; wait for decodes only when too many frames are in flight.
        while self.waiting and (
            final
            or decoder is None
            or decoder.pending > decoder.max_pending
            or decoder.ready(self.waiting[0].frame_ids)
        ):
            batch = self.waiting.popleft()
            correction = self.start_bias.correction if self.start_bias else self.correction
            rows: dict[str, np.ndarray | list[np.ndarray]] = {
                **contract_rows(batch, self.cfg, self.wrench_frame, correction)
            }
            self.rest.add(batch, batch.wrench[:, :3], rows["wrench_tcp"][:, :3])
            if decoder is not None:
                rows["camera0_rgb"] = decoder.frames(batch.frame_ids)  # one part per frame, uncopied
            ep.append(rows)
