"""irdp-serve: hold a trained policy's runner and answer a robot-side client over ZeroMQ.

    irdp-serve --checkpoint runs/flip/last                       # tcp://127.0.0.1:5555
    irdp-serve --checkpoint runs/flip/last --port 0 --force-limit 25 --max-step 0.02 \\
               --workspace 0.2,-0.4,0.0,0.8,0.4,0.5
    irdp-serve --config serve.yaml --set inference.exec_horizon=4   # settings from a file (ServeConfig)

The server owns the runner (consistent inference for SSL models, its caches and its seeded noise),
so a robot loop only sends observation rows and receives targets (`irdp_model.client`; the wire
format and the choice of transport are described there). One request is served at a time: a
second client would interleave with the first's episode, so run one robot per server.

The rule: the server never replies ok with a non-finite or out-of-bounds target. What it checks
is in irdp_model/safety.py (SafetyConfig; defaults in --help):
  observations      pose and wrench finite and within the ingest's bounds, the observed position
                    inside the workspace box; otherwise a bad_value reply and no policy step
  images            PNG/JPEG whose header declares at most --max-image-pixels, checked before decoding
  --workspace B     the box xmin,ymin,zmin,xmax,ymax,zmax [m] in the world/base frame (default: the
                    checkpoint's training TCP range widened by --workspace-margin; none: no box);
                    a target outside it is refused (unsafe_target, with the observed pose to hold)
  --force-limit N   the observed force |F| [N] above which the episode stops: the reply is a
                    safety_stop carrying the observed pose to hold, and every act after it is
                    refused until the client resets
  --max-step M      a target further than M [m] from the observed TCP position is pulled back
                    along the same direction to M: the largest move commanded per 10 Hz period
  --max-turn R      a target orientation more than R [rad] from the observed one is turned back
                    (slerp) to R
A reply says which limits changed the target (`limited`). A non-finite target or a failure
inside the policy step (kind internal) stops the episode like the force limit, with the observed
pose to hold (the runner's caches may hold what made it). Every other way a request can fail
(not one frame, not msgpack, a wrong protocol version, a missing or malformed field) is an error
reply naming what was wrong, and the server keeps serving. A frame over MAX_MESSAGE_BYTES is
dropped by ZeroMQ before it is read (the client sees no reply).

It binds to loopback by default; --host 0.0.0.0 exposes an unauthenticated control port to the
network, so only do that on a closed robot network.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from irdp_data.cli_runner import configure_logging, guarded
from irdp_data.errors import ConfigError, IrdpError
from irdp_model.client import PROTOCOL_VERSION, decode_array, encode_array, pack, unpack
from irdp_model.inference_config import InferenceConfig
from irdp_model.safety import (
    Refused,
    SafetyConfig,
    check_image_header,
    check_observation,
    check_target,
    limit_target,
    with_checkpoint_workspace,
)

__all__ = ["SafetyConfig", "ServeConfig", "PolicyServer", "MAX_MESSAGE_BYTES", "build_parser", "run", "main"]

log = logging.getLogger("irdp_model.serve")  # by name: run as __main__ too

HELP = "serve a checkpoint's runner to a robot-side client (ZeroMQ, loopback by default)"

MAX_MESSAGE_BYTES = 64 * 2**20  # one request frame: a PNG at the default pixel cap, even of noise (~50 MB), fits


def _seed(value: Any) -> int | None:
    if value is None or (isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 2**63):
        return value
    raise Refused("bad_request", f"reset: seed must be an int in [0, 2^63) or nil, got {value!r:.40}")


class PolicyServer:
    """The request handler (`handle`: bytes in, bytes out) and its ZeroMQ REP loop (`serve`)."""

    def __init__(self, runner: Any, safety: SafetyConfig, info: dict[str, Any]) -> None:
        """`safety` as it applies (its workspace box resolved: `with_checkpoint_workspace`)."""
        self.runner, self.safety, self.info = runner, safety, info
        w = runner.policy.config.window
        self.wrench_key, self.use_images = w.wrench_key, w.use_images
        self.image_wh = (w.image_hw[1], w.image_hw[0])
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
        safety = with_checkpoint_workspace(safety, policy.normalizer, w)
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
            return pack(self._reply(data))
        except Refused as err:
            return pack({"ok": False, "error": err.kind, "message": err.message})
        except IrdpError as err:
            return pack({"ok": False, "error": "bad_request", "message": str(err)})
        except Exception as err:  # a runner failure must not take the server down; say what it was
            return pack({"ok": False, "error": "internal", "message": _one_line(err)})

    def _reply(self, data: bytes) -> dict[str, Any]:
        try:
            req = unpack(data)
        except Exception as err:  # msgpack raises several unrelated types for garbage
            raise Refused("bad_request", f"not a msgpack map ({type(err).__name__}: {err})") from None
        if req.get("v") != PROTOCOL_VERSION:
            raise Refused("version", f"protocol version {req.get('v')!r:.40}, this server speaks {PROTOCOL_VERSION}")
        op = req.get("op")
        if op == "hello":
            return {"ok": True, **self.info}
        if op == "reset":
            self.runner.reset(_seed(req.get("seed")))
            self.stopped = None
            return {"ok": True}
        if op == "act":
            return self._act(req.get("obs"))
        if op == "ping":  # liveness, and the transport's own cost: the observation decoded, no policy step
            if "obs" in req:
                self._observation(req["obs"])
            return {"ok": True}
        raise Refused("bad_request", f"unknown op {op!r:.40} (expected hello, reset, act or ping)")

    def _observation(self, obs: Any) -> Any:
        """The request's observation as an ObsRow, every field checked (`Refused` otherwise)."""
        from irdp_model.inference import ObsRow

        if not isinstance(obs, dict):
            raise Refused("bad_request", "act: expected an 'obs' map")
        key = "wrench" if "wrench" in obs else self.wrench_key
        pos, quat, wrench = (_field(obs, name, n) for name, n in (("tcp_pos_m", 3), ("tcp_quat_xyzw", 4), (key, 6)))
        check_observation(pos, quat, wrench, self.safety)
        image = self._image(obs.get("image")) if self.use_images else None
        return ObsRow(image, pos, quat, wrench)

    def _image(self, img: Any) -> np.ndarray:
        """The decoded frame at the policy's image_hw: the area resize the policy applies to any
        other size (the same pixels), so frames of other sizes within an episode still stack."""
        from irdp_data.images import decode_jpeg_or_png, resize_rgb

        if not isinstance(img, dict):
            raise Refused("bad_request", "act: this policy reads images; the observation has none")
        check_image_header(img.get("fmt"), img.get("data"), self.safety.max_image_pixels)
        rgb = decode_jpeg_or_png(img["data"])
        if rgb is None:
            raise Refused("bad_image", f"act: image ({img.get('fmt')!r}) does not decode as PNG/JPEG")
        return resize_rgb(rgb, self.image_wh)

    def _act(self, obs: Any) -> dict[str, Any]:
        row = self._observation(obs)
        if self.stopped is not None:
            return self._hold("safety_stop", row, f"episode stopped ({self.stopped}); reset to start a new one")
        force_n = float(np.linalg.norm(row.wrench[:3]))
        limit = self.safety.force_limit_n
        if limit is not None and force_n > limit:
            self.stopped = f"force {force_n:.1f} N over the {limit:g} N limit"
            return self._hold("safety_stop", row, self.stopped)
        try:
            target = self.runner.act(row)
        except Exception as err:  # its caches may be half updated: no further step from them
            self.stopped = f"the policy step failed: {_one_line(err)}"
            return self._hold("internal", row, f"{self.stopped}; episode stopped, reset to start a new one")
        self.served += 1
        pos, quat, limited = limit_target(target.pos_m, target.quat_xyzw, row.tcp_pos_m, row.tcp_quat_xyzw, self.safety)
        try:
            check_target(pos, quat, self.safety)
        except Refused as err:
            if err.kind == "non_finite_target":  # what made it may sit in the runner's caches
                self.stopped = err.message
                return self._hold("safety_stop", row, f"{err.message}; episode stopped, reset to start a new one")
            return self._hold(err.kind, row, err.message)
        target_map = {
            "pos_m": encode_array(pos),
            "quat_xyzw": encode_array(quat),
            "chunk_row": int(target.chunk_row),
            "fast_step": int(target.fast_step),
            "refreshed": bool(target.refreshed),
        }
        return {"ok": True, "limited": limited, "target": target_map}

    def _hold(self, kind: str, row: Any, message: str) -> dict[str, Any]:
        """A refusal that tells the robot what to do instead: hold the observed pose."""
        return {
            "ok": False,
            "error": kind,
            "message": message,
            "hold_pos_m": encode_array(row.tcp_pos_m),
            "hold_quat_xyzw": encode_array(np.asarray(row.tcp_quat_xyzw)),
        }

    # -- the loop --------------------------------------------------------------------------------
    def serve(self, host: str = "127.0.0.1", port: int = 5555, announce: bool = True) -> None:
        """Bind (port 0: an OS-chosen free port), then answer requests until `stop()`."""
        import zmq

        ctx = zmq.Context.instance()
        sock = ctx.socket(zmq.REP)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.MAXMSGSIZE, MAX_MESSAGE_BYTES)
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
                    sock.send(self._one_request(sock))
        finally:
            sock.close(linger=0)

    def _one_request(self, sock: Any) -> bytes:
        """The reply to the next message; a REP socket must read every frame before it may send."""
        import zmq

        data, extra = sock.recv(), 0
        while sock.getsockopt(zmq.RCVMORE):
            sock.recv()  # dropped one at a time: a many-frame message is not held whole
            extra += 1
        if extra:
            return pack({"ok": False, "error": "bad_request", "message": f"expected one frame, got {extra + 1}"})
        return self.handle(data)

    def stop(self) -> None:
        self._stop.set()


def _one_line(err: Exception) -> str:
    return " ".join(f"{type(err).__name__}: {err}".split())


def _field(obs: dict[str, Any], name: str, n: int) -> np.ndarray:
    """Observation field `name` as n float64 numbers, or `Refused` naming it."""
    if name not in obs:
        raise Refused("bad_request", f"act: observation field {name!r} missing")
    try:
        return decode_array(obs[name]).astype(np.float64).reshape(n)
    except (TypeError, ValueError) as err:
        raise Refused("bad_request", f"act: observation field {name!r} malformed ({err})") from None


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
    """--workspace xmin,ymin,zmin,xmax,ymax,zmax | checkpoint | none -> SafetyConfig's box fields."""
    if text is None:
        return {}
    if text.lower() in ("none", "checkpoint"):
        return {"workspace_min_m": None, "workspace_max_m": None, "workspace_from_checkpoint": text.lower() != "none"}
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 6 or not all(math.isfinite(x) for x in v):
        raise ConfigError(
            f"--workspace: expected xmin,ymin,zmin,xmax,ymax,zmax in metres, checkpoint or none, got {text!r}"
        )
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
        "--workspace",
        default=None,
        help="refuse targets and observed positions outside xmin,ymin,zmin,xmax,ymax,zmax in m; "
        "checkpoint: the training data's TCP range + --workspace-margin; none: no box (default: checkpoint)",
    )
    add_config_flags(
        p, SafetyConfig, ["workspace_margin_m", "max_step_m", "max_turn_rad", "max_image_pixels"], section="safety"
    )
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
        log.info("irdp-serve: stopped after %d steps in %.0f s", server.served, time.perf_counter() - t0)
    return 0


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads
    args = build_parser().parse_args(argv)

    def body() -> int:
        from irdp_data.config import config_from_args

        configure_logging(packages=["irdp_model"])
        return run(config_from_args(ServeConfig, args, {"safety": _workspace(args.workspace)}))

    return guarded(body)


if __name__ == "__main__":
    sys.exit(main())
