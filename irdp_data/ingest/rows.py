"""Grid rows -> the contract's rows (physics) -> the episode, written in order as frames decode."""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from irdp_data.ingest.decode import FrameDecoder
from irdp_data.ingest_config import IngestConfig
from irdp_data.sync import GridBatch, GridSync

if TYPE_CHECKING:  # the store (zarr) is imported when a dataset is written, not by `--help`
    from irdp_data.store import EpisodeWriter

__all__ = ["RowWriter", "contract_rows"]


def contract_rows(batch: GridBatch, cfg: IngestConfig, wrench_frame: str) -> dict[str, np.ndarray]:
    """Grid rows -> contract rows: sign, TCP <-> world wrench, stiffness, virtual target."""
    from irdp_data.compliance import adaptive_stiffness, virtual_target
    from irdp_data.frames import wrench_tcp_to_world, wrench_world_to_tcp

    wrench = cfg.wrench_sign * batch.wrench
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


class RowWriter:
    """Takes the grid's ready batches, hands their new frames to the decoder, and appends the
    batches to the episode in order, each once its frames are decoded."""

    def __init__(self, sync: GridSync, decoder: FrameDecoder | None, cfg: IngestConfig, wrench_frame: str) -> None:
        self.sync = sync
        self.decoder = decoder
        self.cfg = cfg
        self.wrench_frame = wrench_frame
        self.waiting: deque[GridBatch] = deque()  # grid batches whose frames are still being decoded

    def drain(self, ep: EpisodeWriter, final: bool = False) -> None:
        """Append what is ready; `final` waits for every decode (the end of the recording)."""
        decoder = self.decoder
        while (batch := self.sync.pop_ready()) is not None:
            if decoder is not None:
                for fid, msg in batch.new_frames.items():
                    decoder.submit(fid, msg)
                batch.new_frames = {}
            self.waiting.append(batch)
        # Write in order; wait for decodes only when too many frames are in flight.
        while self.waiting and (
            final
            or decoder is None
            or decoder.pending > decoder.max_pending
            or decoder.ready(self.waiting[0].frame_ids)
        ):
            batch = self.waiting.popleft()
            rows: dict[str, np.ndarray | list[np.ndarray]] = {**contract_rows(batch, self.cfg, self.wrench_frame)}
            if decoder is not None:
                rows["camera0_rgb"] = decoder.frames(batch.frame_ids)  # one part per frame, uncopied
            ep.append(rows)
