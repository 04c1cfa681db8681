"""Live observations: raw sensor messages in, the dataset's 10 Hz rows out, by the ingest's own code.

    live = LiveObservations.from_checkpoint("runs/flip/last")      # or from_dataset / IngestConfig
    # in the driver's callbacks, as messages arrive (ROS message objects or plain arrays):
    live.add_frame(image_msg)                                      # or add_frame(t_ns=..., image=rgb)
    live.add_wrench(wrench_msg)                                    # or add_wrench(t_ns=..., wrench=w6)
    live.add_pose(pose_msg)                                        # or add_pose(t_ns=..., pos=p, quat=q)
    # in the 10 Hz loop:
    row = live.latest()          # the newest complete grid row, or None before the grid starts
    row = live.row_at(t_ns)      # the row at grid time t_ns; StreamLateError while a stream lags

There is one implementation of what the ingest does to raw messages, and this class runs it:
samples go through the ingest's `Feeder` (value checks, stamp offsets, one `StampCleaner` per
stream), into the same `GridSync` (newest frame at or before the grid time, pose linear + slerp,
wrench linear or its causal mean), then `contract_rows` (wrench sign and frame, adaptive
stiffness, virtual target) and `decode_frame` (JPEG/PNG/raw decode, resize), and finally the
dataset's dtypes (float32 for the low-dimensional arrays): a row here is what `irdp-data ingest`
stores for the same messages, bit for bit (`irdp-data replay` checks it on recordings).

When a row is ready (the latency this implies; docs/deploy.md works it through):
  - the grid starts at the first instant every stream has data (as the ingest), so no row
    exists before the last stream's first message arrives;
  - the row at grid time t needs a pose and a wrench sample stamped after t (they are
    interpolated between the samples around t) and a camera frame at or after t (the frame is
    the newest at or before t, and a later one may still come until then);
  - each StampCleaner holds a sample until a stamp `reorder_window_s` newer arrived, to put
    out-of-order stamps back in order.
So row t is complete about max(reorder_window_s + one sample period, camera period) after t,
plus the drivers' delivery delay. `reorder_window_s` may be lowered for a driver that delivers
every stream in stamp order (it changes which stamps are refused, never a value).

Late or missing streams are reported, never filled: `row_at` raises StreamLateError naming each
stream that has not reached t (and by how much); `status(now_ns)` reports every stream's newest
stamp and lag. A stream that jumps or goes back raises TimestampError, a NaN raises BadValueError,
exactly as the ingest refuses them; `reset()` starts over. The methods take one lock, so
driver callbacks on several threads may feed it while the control loop reads.

No torch, no irdp_model: this is the ground floor (DESIGN.md).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from irdp_data.config import load_config
from irdp_data.errors import ConfigError, IrdpError, TimestampError
from irdp_data.ft_calibration import Correction, Mount, mount_from_offset
from irdp_data.ingest.decode import decode_frame
from irdp_data.ingest.feed import Feeder
from irdp_data.ingest.rows import StartBias, contract_rows
from irdp_data.ingest.streams import KINDS, StreamChoice
from irdp_data.ingest.tf_chain import TfChain
from irdp_data.ingest_config import IngestConfig, with_dataset_settings
from irdp_data.sync import GridSync, StampRefusal

__all__ = [
    "LiveObservations",
    "StreamLateError",
    "ingest_config_from",
    "stored_config",
    "config_correction",
    "CONTRACT_DTYPES",
]

# The stored dtypes of the dataset contract (irdp_data.store.CONTRACT, without importing zarr).
CONTRACT_DTYPES = {
    "timestamp": np.float64,
    "camera0_rgb": np.uint8,
    "tcp_pos": np.float32,
    "tcp_quat": np.float32,
    "wrench_tcp": np.float32,
    "wrench_world": np.float32,
    "stiffness": np.float32,
    "virtual_target": np.float32,
}


_F = TypeVar("_F", bound=Callable[..., Any])


def _locked(method: _F) -> _F:
    """Drivers call back on their own threads: one lock serialises feeding and reading."""

    @functools.wraps(method)
    def wrapper(self: LiveObservations, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            return method(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]


class StreamLateError(IrdpError):
    """A row was asked for before every stream delivered the samples it needs."""

    def __init__(self, t_ns: int, late: dict[str, str]) -> None:
        self.t_ns = t_ns
        self.late = late  # stream -> why ("no message yet", "newest stamp -12.3 ms from t ...")
        detail = "; ".join(f"{k}: {v}" for k, v in late.items())
        super().__init__(f"row at t={t_ns / 1e9:.6f}s is not complete: {detail}")


def ingest_config_from(path: str | Path) -> dict[str, Any]:
    """The stored ingest configuration of a dataset (its root attributes) or of a checkpoint
    (config.json's `ingest_config`, written by irdp-train since this field exists)."""
    path = Path(path)
    if (path / "config.json").is_file():
        meta = json.loads((path / "config.json").read_text())
        if "ingest_config" not in meta:
            raise ConfigError(
                f"{path}: the checkpoint holds no ingest configuration (trained before irdp-train stored it); "
                "give the training dataset instead (--dataset)"
            )
        return dict(meta["ingest_config"])
    if (path / "zarr.json").is_file():
        attrs = json.loads((path / "zarr.json").read_text()).get("attributes", {})
        if "ingest_config" not in attrs:
            raise ConfigError(f"{path}: the dataset holds no ingest configuration")
        return dict(attrs["ingest_config"])
    raise ConfigError(f"{path}: expected a checkpoint folder (config.json) or a dataset (zarr.json)")


def stored_config(data: dict[str, Any], overrides: dict[str, Any] | None = None) -> IngestConfig:
    """The IngestConfig a stored ingest configuration (`ingest_config_from`) holds, with `overrides`."""
    data = {**data, **(overrides or {})}
    if isinstance(data.get("image_size"), list):
        data["image_size"] = tuple(data["image_size"])
    return with_dataset_settings(load_config(IngestConfig, None, data), data)  # from before the key: off


def config_correction(cfg: IngestConfig) -> Correction:
    """The wrist sensor's correction an ingest configuration names (no TF lookup: on the robot
    the mount is --sensor-offset, or the default identity)."""
    mount = Mount() if cfg.sensor_offset is None else mount_from_offset(cfg.sensor_offset)
    return Correction(cfg.ft_calibration, mount)


class LiveObservations:
    """Feed raw messages as they arrive; ask for the 10 Hz rows of the dataset contract."""

    def __init__(
        self,
        cfg: IngestConfig,
        *,
        wrench_frame: str = "tcp",
        camera: bool | None = None,
        topics: dict[str, str] | None = None,
        tf_chain: TfChain | None = None,
        history: int = 64,
        source: str = "live",
        correction: Correction | None = None,
    ) -> None:
        """`wrench_frame`: the frame the sensor reports in ("tcp": its own, or "world" for a
        base-frame estimate); `camera`: whether a camera stream is expected (default:
        not cfg.no_camera); `topics`: names used in error messages; `tf_chain`: for a /tf pose
        stream; `history`: completed rows kept for `row_at`; `correction`: the wrist sensor's
        calibration and mount (default: cfg.ft_calibration at cfg.sensor_offset, as the ingest
        applies them; with cfg.wrench_bias "auto" the first rows wait for the still start)."""
        if wrench_frame not in ("tcp", "world"):
            raise ConfigError(f"wrench_frame: expected tcp or world, got {wrench_frame!r}")
        self.cfg = with_dataset_settings(cfg, None)  # unless told: decoded as a new dataset would be
        self.wrench_frame = wrench_frame
        self.correction = correction if correction is not None else config_correction(cfg)
        if wrench_frame != "tcp" and (self.correction.active or cfg.wrench_bias):
            raise ConfigError("a wrist sensor's correction needs wrench_frame tcp (the sensor's own frame)")
        self.camera = (not cfg.no_camera) if camera is None else bool(camera)
        kinds = [k for k in KINDS if k != "camera" or self.camera]
        self.topics = {k: (topics or {}).get(k, f"<{k}>") for k in kinds}
        self.source = source
        self._tf_template = tf_chain
        self._history_len = history
        self._lock = threading.RLock()
        self.reset()

    @classmethod
    def from_ingest_config(cls, stored: dict[str, Any], **kwargs: Any) -> LiveObservations:
        """From a stored ingest configuration; `reorder_window_s=` etc. among kwargs override it."""
        fields = {f.name for f in dataclasses.fields(IngestConfig)}
        overrides = {k: kwargs.pop(k) for k in list(kwargs) if k in fields}
        return cls(stored_config(stored, overrides), **kwargs)

    @classmethod
    def from_checkpoint(cls, path: str | Path, **kwargs: Any) -> LiveObservations:
        return cls.from_ingest_config(ingest_config_from(path), **kwargs)

    @classmethod
    def from_dataset(cls, path: str | Path, **kwargs: Any) -> LiveObservations:
        return cls.from_ingest_config(ingest_config_from(path), **kwargs)

    @_locked
    def reset(self) -> None:
        """Forget every sample and row (a new episode, or after a stream error)."""
        cfg = self.cfg
        self.sync = GridSync(cfg.rate_hz, camera=self.camera, wrench_mean_ns=round(cfg.wrench_mean_s * 1e9))
        tf = self._tf_template
        tf = None if tf is None else TfChain(tf.child, tf.root, tf.static_topic)
        choice = StreamChoice(topics=dict(self.topics), msgtypes={})
        self.feeder = Feeder(choice, cfg, self.source, self.sync, tf)
        self.start_bias = StartBias(cfg, self.correction) if cfg.wrench_bias == "auto" else None
        self._images: dict[int, np.ndarray] = {}
        # rows not yet taken by pop_rows: bounded like the history, so a loop that never pops
        # (it uses latest / row_at) does not grow; `rows_unpopped_dropped` counts what fell out
        self._pending: deque[dict[str, np.ndarray]] = deque(maxlen=self._history_len)
        self.rows_unpopped_dropped = 0
        self._history: deque[dict[str, np.ndarray]] = deque(maxlen=self._history_len)
        self.newest_ns: dict[str, int | None] = dict.fromkeys(self.topics)  # newest stamp fed, offset applied

    # -- feeding -------------------------------------------------------------------------------
    @_locked
    def add_frame(self, msg: Any = None, *, t_ns: int | None = None, image: Any = None) -> None:
        """A camera frame: a CompressedImage / Image message, or `t_ns` (header stamp) with an
        (H, W, 3) uint8 RGB array or an `irdp_data.ingest.decode.Compressed`."""
        self._check_kind("camera")
        if msg is not None:
            self._guard("camera", lambda: self.feeder.take_message(msg, ["camera"], self.topics["camera"]))
        else:
            self._stamp_given(t_ns, image, "image")
            self._guard("camera", lambda: self.feeder.frame(int(t_ns), image))  # type: ignore[arg-type]
        self._note("camera", msg, t_ns)

    @_locked
    def add_wrench(self, msg: Any = None, *, t_ns: int | None = None, wrench: Any = None) -> None:
        """A wrench: a WrenchStamped / FrankaState message, or `t_ns` with 6 values Fx..Tz [N, N m]
        as the sensor reports them (the configured sign and frame are applied here)."""
        topic = self.topics["wrench"]
        if msg is not None:
            self._guard("wrench", lambda: self.feeder.take_message(msg, ["wrench"], topic))
        else:
            self._stamp_given(t_ns, wrench, "wrench")
            values = [float(v) for v in np.asarray(wrench, np.float64).reshape(6)]
            self._guard("wrench", lambda: self.feeder.wrench(int(t_ns), values, topic))  # type: ignore[arg-type]
        self._note("wrench", msg, t_ns)

    @_locked
    def add_pose(self, msg: Any = None, *, t_ns: int | None = None, pos: Any = None, quat: Any = None) -> None:
        """The TCP pose: a PoseStamped / TransformStamped / FrankaState / TFMessage (with a
        tf_chain) message, or `t_ns` with pos [m] (3,) and quat x,y,z,w (4,), world from TCP."""
        topic = self.topics["pose"]
        if msg is not None:
            self._guard("pose", lambda: self.feeder.take_message(msg, ["pose"], topic))
        else:
            self._stamp_given(t_ns, pos, "pos")
            self._stamp_given(t_ns, quat, "quat")
            p = [float(v) for v in np.asarray(pos, np.float64).reshape(3)]
            q = [float(v) for v in np.asarray(quat, np.float64).reshape(4)]
            self._guard("pose", lambda: self.feeder.pose(int(t_ns), p, q, topic))  # type: ignore[arg-type]
        self._note("pose", msg, t_ns)

    @_locked
    def add_tf_static(self, msg: Any) -> None:
        """A /tf_static TFMessage (with a tf_chain)."""
        if self.feeder.tf is None:
            raise ConfigError("add_tf_static: this LiveObservations has no tf_chain")
        self.feeder.take_message(msg, ["tf_static"], "/tf_static")

    def add(self, kind: str, msg: Any) -> None:
        """A message object for stream `kind` ("camera", "wrench", "pose" or "tf_static")."""
        if kind == "tf_static":
            self.add_tf_static(msg)
            return
        getattr(self, {"camera": "add_frame", "wrench": "add_wrench", "pose": "add_pose"}[kind])(msg)

    @_locked
    def finish(self) -> None:
        """No more messages (the end of a replayed recording): release what the cleaners hold."""
        try:
            self.feeder.finish()
        except StampRefusal as err:
            raise TimestampError(
                err.reason, file=self.source, topic=self.topics.get(err.kind or ""), t_ns=err.t_ns
            ) from None
        self._drain(final=True)

    # -- rows ----------------------------------------------------------------------------------
    @_locked
    def pop_rows(self) -> dict[str, np.ndarray] | None:
        """The grid rows completed since the last call, stacked (the dataset's keys and dtypes),
        or None. Call it at least every `history` rows (replay calls it after every message)."""
        if not self._pending:
            return None
        rows = list(self._pending)
        self._pending.clear()
        return {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}

    @_locked
    def latest(self) -> dict[str, np.ndarray] | None:
        """The newest complete row (one row: arrays without the leading axis), or None."""
        return _one(self._history[-1]) if self._history else None

    @property
    def grid_start_ns(self) -> int | None:
        """The first grid time (once every stream has data), as the ingest's grid."""
        return self.sync.t0_ns

    @property
    def period_ns(self) -> int:
        return self.sync.period_ns

    @_locked
    def row_at(self, t_ns: int) -> dict[str, np.ndarray]:
        """The row at grid time `t_ns` (one of grid_start_ns + k * period_ns, among the last
        `history` rows); StreamLateError while some stream has not reached it."""
        t0 = self.sync.t0_ns
        if t0 is not None and (t_ns - t0) % self.sync.period_ns != 0:
            raise ConfigError(
                f"row_at: t={t_ns / 1e9:.6f}s is not a grid time (grid starts {t0 / 1e9:.6f}s, period "
                f"{self.sync.period_ns / 1e6:g} ms)"
            )
        for row in reversed(self._history):
            if int(row["_t_ns"][0]) == t_ns:
                return _one(row)
        if self._history and t_ns < int(self._history[0]["_t_ns"][0]):
            raise ConfigError(f"row_at: t={t_ns / 1e9:.6f}s is older than the {len(self._history)} rows kept")
        raise StreamLateError(t_ns, self._late(t_ns))

    @_locked
    def status(self, now_ns: int) -> dict[str, dict[str, Any]]:
        """Per stream: its newest stamp fed and how far it is behind `now_ns` [ms] (None: no message)."""
        return {
            k: {"newest_stamp_ns": t, "lag_ms": None if t is None else (now_ns - t) * 1e-6}
            for k, t in self.newest_ns.items()
        }

    # -- internals -----------------------------------------------------------------------------
    def _late(self, t_ns: int) -> dict[str, str]:
        late = {}
        for kind, newest in self.newest_ns.items():
            if newest is None:
                late[kind] = "no message yet"
            elif newest + (kind == "camera") <= t_ns + round(self.cfg.reorder_window_s * 1e9):  # camera: at t is enough
                late[kind] = (
                    f"newest stamp {(newest - t_ns) * 1e-6:+.1f} ms from t (needs one past t + the reorder window)"
                )
        if not late:
            late["grid"] = "rows are written once every stream passed t; none has yet"
        return late

    def _check_kind(self, kind: str) -> None:
        if kind not in self.topics:
            raise ConfigError(f"add_frame: this LiveObservations expects no camera (no_camera={self.cfg.no_camera})")

    @staticmethod
    def _stamp_given(t_ns: int | None, value: Any, name: str) -> None:
        if t_ns is None or value is None:
            raise ConfigError(
                f"expected a message, or t_ns= and {name}=, got t_ns={t_ns!r} and {name}={type(value).__name__}"
            )

    def _note(self, kind: str, msg: Any, t_ns: int | None) -> None:
        from irdp_data.messages import has_header, stamp_ns

        if msg is not None and kind == "pose" and self.feeder.tf is not None:
            t_ns = self.feeder.tf.last_ns  # a TFMessage has no header: the chain's newest stamp
        elif msg is not None and has_header(msg):
            t_ns = stamp_ns(msg)
        if t_ns is not None:
            t = int(t_ns) + round(getattr(self.cfg, f"{kind}_offset_s") * 1e9)
            prev = self.newest_ns[kind]
            self.newest_ns[kind] = t if prev is None else max(prev, t)
        self._drain()

    def _guard(self, kind: str, push: Callable[[], None]) -> None:
        try:
            push()
        except StampRefusal as err:
            raise TimestampError(err.reason, file=self.source, topic=self.topics[kind], t_ns=err.t_ns) from None

    def _drain(self, final: bool = False) -> None:
        while (batch := self.sync.pop_ready()) is not None:
            for ready in self.start_bias.push(batch) if self.start_bias else [batch]:
                self._emit(ready)
        if final and self.start_bias:
            for ready in self.start_bias.finish():
                self._emit(ready)

    def _emit(self, batch: Any) -> None:
        correction = self.start_bias.correction if self.start_bias else self.correction
        rows = contract_rows(batch, self.cfg, self.wrench_frame, correction)
        if self.camera:
            topic = self.topics["camera"]
            for fid, handle in batch.new_frames.items():
                self._images[fid] = decode_frame(
                    handle, self.cfg.image_size, self.source, topic, self.cfg.jpeg_scaled_decode
                )
            ids = batch.frame_ids
            rows["camera0_rgb"] = np.stack([self._images[int(i)] for i in ids])
            for fid in [f for f in self._images if f < int(ids[-1])]:
                del self._images[fid]
        typed = {k: np.asarray(v, CONTRACT_DTYPES[k]) for k, v in rows.items()}
        self.rows_unpopped_dropped += max(0, len(self._pending) + 1 - self._history_len)
        self._pending.append(typed)
        for r in range(len(batch)):
            one = {k: v[r : r + 1] for k, v in typed.items()}
            one["_t_ns"] = batch.t_ns[r : r + 1]
            self._history.append(one)


def _one(row: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = {k: v[0] for k, v in row.items() if k != "_t_ns"}
    out["t_ns"] = row["_t_ns"][0]
    return out
