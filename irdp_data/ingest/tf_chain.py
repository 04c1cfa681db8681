"""The TCP pose from /tf: the chain of transforms from the world (root) frame down to the TCP."""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np

from irdp_data.errors import MissingStreamError
from irdp_data.ingest.streams import TF_MSGTYPE, StreamChoice
from irdp_data.ingest_config import IngestConfig
from irdp_data.readers.base import Recording

__all__ = ["TfChain"]


class TfChain:
    """Pose of one frame from /tf: the chain of transforms from `root` down to `child`.

    Keeps the newest transform of every edge and, whenever an edge changes and the chain reaches
    `root`, composes root <- ... <- child; the stamp is the newest stamp on the chain.
    """

    def __init__(self, child: str, root: str, static_topic: str | None) -> None:
        self.child = child.lstrip("/")
        self.root = root.lstrip("/")
        self.static_topic = static_topic
        self.edges: dict[str, tuple[str, int, np.ndarray, np.ndarray]] = {}  # child -> (parent, stamp, pos, quat)
        self.last_ns: int | None = None

    @classmethod
    def for_recording(cls, rec: Recording, choice: StreamChoice, cfg: IngestConfig) -> TfChain | None:
        """The chain for a /tf pose stream; without pose_parent_frame, the root is found by a first
        pass over the TF topics alone (small next to images)."""
        if choice.msgtypes.get("pose") != TF_MSGTYPE:
            return None
        topic = choice.topics["pose"]
        static = "/tf_static" if topic == "/tf" and any(t.name == "/tf_static" for t in rec.topics) else None
        child = (cfg.pose_child_frame or "").lstrip("/")
        root = cfg.pose_parent_frame
        if root is None:
            root = _tree_root(rec, [t for t in (topic, static) if t], child, topic)
        return cls(child, root, static)

    def update(self, msg: Any, m: ModuleType, static: bool = False) -> tuple[int, list[float], list[float]] | None:
        """Take a TFMessage's transforms (`m`: irdp_data.messages); the child's pose (stamp_ns, pos, quat) when it changed."""
        from irdp_data.frames import compose_poses

        touched = False
        for tr in msg.transforms:
            child = str(tr.child_frame_id).lstrip("/")
            pos, quat = m.pose7(tr)
            stamp = -1 if static else m.stamp_ns(tr)  # static edges never set the stamp
            self.edges[child] = (str(tr.header.frame_id).lstrip("/"), stamp, pos, quat)
            touched = True
        if not touched or self.child not in self.edges:
            return None
        frame, stamp_ns = self.child, -1
        pos, quat = np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])
        seen = set()
        while frame != self.root and frame in self.edges and frame not in seen:
            seen.add(frame)
            parent, stamp, p, q = self.edges[frame]
            pos, quat = compose_poses(p, q, pos, quat)
            stamp_ns = max(stamp_ns, stamp)
            frame = parent
        if frame != self.root or stamp_ns < 0 or stamp_ns == self.last_ns:
            return None  # the chain is not complete yet, or nothing on it changed
        self.last_ns = stamp_ns
        return stamp_ns, pos.tolist(), quat.tolist()


def _tree_root(rec: Recording, tf_topics: list[str], child: str, topic: str) -> str:
    """The root of the TF tree above `child`, from one pass over the TF topics."""
    parents: dict[str, str] = {}
    for raw in rec.messages(tf_topics):
        for tr in raw.msg.transforms:
            parents[str(tr.child_frame_id).lstrip("/")] = str(tr.header.frame_id).lstrip("/")
    if child not in parents:
        raise MissingStreamError(f"no transform with child frame {child!r}", file=str(rec.path), topic=topic)
    root, seen = child, set()
    while root in parents and root not in seen:
        seen.add(root)
        root = parents[root]
    return root
