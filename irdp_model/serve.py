"""irdp-serve: hold a trained policy's runner and answer a robot-side client over ZeroMQ.

    irdp-serve --checkpoint runs/flip/last                       # tcp://127.0.0.1:5555
    irdp-serve --checkpoint runs/flip/last --port 0 --force-limit 25 --max-step 0.02 \\
               --workspace 0.2,-0.4,0.0,0.8,0.4,0.5
    irdp-serve --config serve.yaml --set inference.exec_horizon=4   # settings from a file (ServeConfig)

The server owns the runner (consistent inference for SSL models, its caches and its seeded noise),
so a robot loop only sends observation rows and receives targets (`irdp_model.client`; the wire
format and the choice of transport are described there). One request is served at a time: a
second client would interleave with the first's episode, so run one robot per server.

Safety the server enforces on every step (SafetyConfig; each can be switched off with 0 / "none",
the defaults are in --help):
  --force-limit N   the observed force |F| [N] above which the episode stops: the reply is a
                    safety_stop carrying the observed pose to hold, and every act after it is
                    refused until the client resets
  --workspace B     target positions are clipped into the box xmin,ymin,zmin,xmax,ymax,zmax [m]
                    in the world/base frame
  --max-step M      a target further than M [m] from the observed TCP position is pulled back
                    along the same direction to M: the largest move commanded per 10 Hz period
  --max-turn R      a target orientation more than R [rad] from the observed one is turned back
                    (slerp) to R
A reply says which limits changed the target (`limited`). A request that cannot be read (not
msgpack, a wrong protocol version, a missing field) gets an error reply naming what was wrong,
and the server keeps serving.

It binds to loopback by default; --host 0.0.0.0 exposes an unauthenticated control port to the
network, so only do that on a closed robot network.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from irdp_data.cli_runner import guarded
from irdp_data.errors import ConfigError, IrdpError
from irdp_model.client import PROTOCOL_VERSION, decode_array, encode_array, pack, unpack
from irdp_model.inference_config import InferenceConfig

__all__ = ["SafetyConfig", "ServeConfig", "PolicyServer", "build_parser", "run", "main"]

HELP = "serve a checkpoint's runner to a robot-side client (ZeroMQ, loopback by default)"


def _off_if_zero(text: str) -> float | None:
    """A limit flag's value: 0 switches the limit off."""
    value = float(text)
    return None if value == 0 else value


@dataclass(frozen=True)
class SafetyConfig:
    """Limits the server applies to every step; None switches one off."""

    force_limit_n: float | None = field(
        default=50.0, metadata={"flag": "--force-limit", "parse": _off_if_zero}
    )  # stop the episode above this observed |F| in N (0: off)
    workspace_min_m: tuple[float, float, float] | None = None  # target positions are clipped into [min, max]
    workspace_max_m: tuple[float, float, float] | None = None
    max_step_m: float | None = field(
        default=0.05, metadata={"flag": "--max-step", "parse": _off_if_zero}
    )  # largest target distance from the observed TCP position per step in m (0: off)
    max_turn_rad: float | None = field(
        default=None, metadata={"flag": "--max-turn", "parse": _off_if_zero}
    )  # largest target rotation from the observed TCP orientation per step in rad (0: off)

    def __post_init__(self) -> None:
        if self.force_limit_n is not None and not self.force_limit_n > 0:
            raise ConfigError(f"--force-limit: expected > 0 N, got {self.force_limit_n}")
        if self.max_step_m is not None and not self.max_step_m > 0:
            raise ConfigError(f"--max-step: expected > 0 m, got {self.max_step_m}")
        if self.max_turn_rad is not None and not 0 < self.max_turn_rad <= math.pi:
            raise ConfigError(f"--max-turn: expected 0 < angle <= pi rad, got {self.max_turn_rad}")
        if (self.workspace_min_m is None) != (self.workspace_max_m is None):
            raise ConfigError("--workspace: expected both corners")
        if self.workspace_min_m is not None and any(
            lo >= hi for lo, hi in zip(self.workspace_min_m, self.workspace_max_m or ())
        ):
            raise ConfigError(
                f"--workspace: expected min < max on each axis, got {self.workspace_min_m} .. {self.workspace_max_m}"
            )


class _BadRequest(Exception):
    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind, self.message = kind, message


def _turn_limit(quat: np.ndarray, observed: np.ndarray, max_rad: float) -> np.ndarray | None:
    """The target orientation turned back towards the observed one to `max_rad`, or None if within."""
    from irdp_data.sync import slerp

    q, q0 = np.asarray(quat, np.float64), np.asarray(observed, np.float64)
    q, q0 = q / np.linalg.norm(q), q0 / np.linalg.norm(q0)
    angle = 2.0 * math.acos(min(1.0, abs(float(np.dot(q, q0)))))
    if angle <= max_rad:
        return None
    return slerp(q0[None], q[None], np.array([max_rad / angle]))[0]


def _limit(pos_m: np.ndarray, observed_m: np.ndarray, safety: SafetyConfig) -> tuple[np.ndarray, list[str]]:
    """The target position after the workspace box and the per-period step limit."""
    limited = []
    pos = np.asarray(pos_m, np.float64)
    if safety.workspace_min_m is not None:
        clipped = np.clip(pos, safety.workspace_min_m, safety.workspace_max_m)
        if not np.array_equal(clipped, pos):
            limited.append("workspace")
        pos = clipped
    if safety.max_step_m is not None:
        step = pos - observed_m
        dist = float(np.linalg.norm(step))
        if dist > safety.max_step_m:
            pos = observed_m + step * (safety.max_step_m / dist)
            limited.append("max_step")
    return pos, limited


class PolicyServer:
    """The request handler (`handle`: bytes in, bytes out) and its ZeroMQ REP loop (`serve`)."""

    def __init__(self, runner: Any, safety: SafetyConfig, info: dict[str, Any]) -> None:
        self.runner, self.safety, self.info = runner, safety, info
        w = runner.policy.config.window
        self.wrench_key, self.use_images = w.wrench_key, w.use_images
        self.stopped: str | None = None  # why the episode was stopped, until the next reset
        self.served = 0
        self._stop = threading.Event()
        self.endpoint: str | None = None
        self.ready = threading.Event()

    @classmethod
    def from_checkpoint(
        cls, checkpoint: str, inference: Any, safety: SafetyConfig, device: str = "cpu"
    ) -> PolicyServer:
        from irdp_model.inference import make_runner
        from irdp_model.policy import Policy

        policy = Policy.load(checkpoint, device)
        runner = make_runner(policy, inference)
        w = policy.config.window
        info = {
            "server": "irdp-serve",
            "protocol": PROTOCOL_VERSION,
            "checkpoint": str(checkpoint),
            "policy": {
                "variant": policy.config.variant,
                "step": policy.step,
                "use_images": w.use_images,
                "wrench_key": w.wrench_key,
                "image_hw": list(w.image_hw),
                "n_obs_steps": w.n_obs_steps,
                "horizon": w.horizon,
                "uses_attention": bool(policy.model.attention_modules()),
            },
            "inference": {**asdict(inference), "runner": type(runner).__name__, "loop": runner.loop},
            "safety": asdict(safety),
        }
        return cls(runner, safety, info)

    # -- one request -----------------------------------------------------------------------------
    def handle(self, data: bytes) -> bytes:
        """Any bytes -> a reply; never raises for a bad request (the loop must keep serving)."""
        try:
            try:
                req = unpack(data)
            except Exception as err:  # msgpack raises several unrelated types for garbage
                raise _BadRequest("bad_request", f"not a msgpack map ({type(err).__name__}: {err})") from None
            if req.get("v") != PROTOCOL_VERSION:
                raise _BadRequest(
                    "version", f"protocol version {req.get('v')!r}, this server speaks {PROTOCOL_VERSION}"
                )
            op = req.get("op")
            if op == "hello":
                return pack({"ok": True, **self.info})
            if op == "reset":
                seed = req.get("seed")
                if seed is not None and not isinstance(seed, int):
                    raise _BadRequest("bad_request", f"reset: seed must be an int or nil, got {type(seed).__name__}")
                self.runner.reset(seed)
                self.stopped = None
                return pack({"ok": True})
            if op == "act":
                return self._act(req.get("obs"))
            if op == "ping":  # liveness, and the transport's own cost: the observation decoded, no policy step
                if "obs" in req:
                    self._observation(req["obs"])
                return pack({"ok": True})
            raise _BadRequest("bad_request", f"unknown op {op!r} (expected hello, reset, act or ping)")
        except _BadRequest as err:
            return pack({"ok": False, "error": err.kind, "message": err.message})
        except IrdpError as err:
            return pack({"ok": False, "error": "bad_request", "message": str(err)})
        except Exception as err:  # a runner failure must not take the server down; say what it was
            return pack(
                {
                    "ok": False,
                    "error": "internal",
                    "message": f"{type(err).__name__}: {err} (reset before acting again)",
                }
            )

    def _observation(self, obs: Any) -> tuple[Any, np.ndarray]:
        from irdp_model.inference import ObsRow

        if not isinstance(obs, dict):
            raise _BadRequest("bad_request", "act: expected an 'obs' map")
        try:
            pos = decode_array(obs["tcp_pos_m"]).astype(np.float64).reshape(3)
            quat = decode_array(obs["tcp_quat_xyzw"]).reshape(4)
            key = "wrench" if "wrench" in obs else self.wrench_key
            wrench = decode_array(obs[key]).reshape(6)
            image = self._image(obs.get("image")) if self.use_images else None
        except _BadRequest:
            raise
        except (KeyError, TypeError, ValueError) as err:
            raise _BadRequest("bad_request", f"act: observation field {err} missing or malformed") from None
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat)) and np.all(np.isfinite(wrench))):
            raise _BadRequest("bad_value", "act: non-finite pose or wrench")
        return ObsRow(image, pos, quat, wrench), wrench

    def _image(self, img: Any) -> np.ndarray:
        from irdp_data.images import decode_jpeg_or_png

        if not isinstance(img, dict):
            raise _BadRequest("bad_request", "act: this policy reads images; the observation has none")
        rgb = decode_jpeg_or_png(img["data"]) if img.get("fmt") in ("png", "jpeg") else None
        if rgb is None:
            raise _BadRequest("bad_image", f"act: image ({img.get('fmt')!r}) does not decode as PNG/JPEG")
        return rgb

    def _act(self, obs: Any) -> bytes:
        row, wrench = self._observation(obs)
        if self.stopped is not None:
            return self._stop_reply(row, f"episode stopped ({self.stopped}); reset to start a new one")
        force_n = float(np.linalg.norm(np.asarray(wrench[:3], np.float64)))
        limit = self.safety.force_limit_n
        if limit is not None and force_n > limit:
            self.stopped = f"force {force_n:.1f} N over the {limit:g} N limit"
            return self._stop_reply(row, self.stopped)
        target = self.runner.act(row)
        self.served += 1
        pos, limited = _limit(target.pos_m, row.tcp_pos_m, self.safety)
        quat = np.asarray(target.quat_xyzw, np.float64)
        if self.safety.max_turn_rad is not None:
            turned = _turn_limit(quat, np.asarray(row.tcp_quat_xyzw, np.float64), self.safety.max_turn_rad)
            if turned is not None:
                quat = turned
                limited.append("max_turn")
        reply = {
            "ok": True,
            "limited": limited,
            "target": {
                "pos_m": encode_array(pos),
                "quat_xyzw": encode_array(quat),
                "chunk_row": int(target.chunk_row),
                "fast_step": int(target.fast_step),
                "refreshed": bool(target.refreshed),
            },
        }
        return pack(reply)

    def _stop_reply(self, row: Any, message: str) -> bytes:
        return pack(
            {
                "ok": False,
                "error": "safety_stop",
                "message": message,
                "hold_pos_m": encode_array(row.tcp_pos_m),
                "hold_quat_xyzw": encode_array(np.asarray(row.tcp_quat_xyzw)),
            }
        )

    # -- the loop --------------------------------------------------------------------------------
    def serve(self, host: str = "127.0.0.1", port: int = 5555, announce: bool = True) -> None:
        """Bind (port 0: an OS-chosen free port), then answer requests until `stop()`."""
        import zmq

        ctx = zmq.Context.instance()
        sock = ctx.socket(zmq.REP)
        sock.setsockopt(zmq.LINGER, 0)
        try:
            if port == 0:
                port = sock.bind_to_random_port(f"tcp://{host}")
            else:
                sock.bind(f"tcp://{host}:{port}")
        except zmq.ZMQError as err:
            sock.close()
            raise ConfigError(f"irdp-serve: cannot listen on tcp://{host}:{port}: {err}") from None
        self.endpoint = f"tcp://{host}:{port}"
        if announce:
            print(f"irdp-serve: listening on {self.endpoint}", flush=True)
        self.ready.set()
        try:
            while not self._stop.is_set():
                if sock.poll(100, zmq.POLLIN):
                    sock.send(self.handle(sock.recv()))
        finally:
            sock.close(linger=0)

    def stop(self) -> None:
        self._stop.set()


# --------------------------------------------------------------------------------------------
# CLI


@dataclass
class ServeConfig:
    """One server: what it holds, where it listens, how it runs the policy and the limits it enforces."""

    checkpoint: str = field(default="", metadata={"required": True})  # checkpoint folder (e.g. runs/flip/last)
    host: str = "127.0.0.1"  # address to listen on (127.0.0.1: loopback only)
    port: int = 5555  # TCP port (0: a free port, printed at start)
    device: str = "cpu"  # torch device
    threads: int = 0  # torch threads (0: torch's default)
    inference: InferenceConfig = field(default_factory=InferenceConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)


SERVE_INFERENCE_FLAGS = ("mode", "exec_horizon", "latency_steps", "seed", "fast_path")


def _workspace(text: str | None) -> dict[str, Any]:
    """--workspace xmin,ymin,zmin,xmax,ymax,zmax (or none) -> the two SafetyConfig corners."""
    if text is None:
        return {}
    if text.lower() == "none":
        return {"workspace_min_m": None, "workspace_max_m": None}
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 6 or not all(math.isfinite(x) for x in v):
        raise ConfigError(f"--workspace: expected xmin,ymin,zmin,xmax,ymax,zmax in metres, got {text!r}")
    return {"workspace_min_m": v[:3], "workspace_max_m": v[3:]}


def build_parser() -> argparse.ArgumentParser:
    from irdp_data.config import add_config_flags, add_config_options

    p = argparse.ArgumentParser(
        prog="irdp-serve", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_config_options(p, "ServeConfig's fields, sections `inference:` and `safety:`")
    add_config_flags(p, ServeConfig, ["checkpoint", "host", "port"])
    add_config_flags(p, InferenceConfig, SERVE_INFERENCE_FLAGS, section="inference")
    add_config_flags(p, SafetyConfig, ["force_limit_n"], section="safety")
    p.add_argument(
        "--workspace", default=None, help="clip targets into xmin,ymin,zmin,xmax,ymax,zmax in m (default: none, off)"
    )
    add_config_flags(p, SafetyConfig, ["max_step_m", "max_turn_rad"], section="safety")
    add_config_flags(p, ServeConfig, ["device", "threads"])
    return p


def run(cfg: ServeConfig) -> int:
    """Load the checkpoint and serve until Ctrl-C."""
    if cfg.threads > 0:
        import torch

        torch.set_num_threads(cfg.threads)
    server = PolicyServer.from_checkpoint(cfg.checkpoint, cfg.inference, cfg.safety, cfg.device)
    t0 = time.perf_counter()
    try:
        server.serve(cfg.host, cfg.port)
    except KeyboardInterrupt:
        print(f"irdp-serve: stopped after {server.served} steps in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads
    args = build_parser().parse_args(argv)

    def body() -> int:
        from irdp_data.config import config_from_args

        return run(config_from_args(ServeConfig, args, {"safety": _workspace(args.workspace)}))

    return guarded(body)


if __name__ == "__main__":
    sys.exit(main())
