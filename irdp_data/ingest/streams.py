"""Which topics a recording's camera / wrench / pose streams come from.

With one topic of each kind the topics are found by message type; among several pose topics,
names that say "cmd", "command", "desired", "target" or "goal" are commands, not measurements,
and are passed over. Otherwise the user chooses with the topic flags.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from irdp_data.errors import AmbiguousStreamError, MissingStreamError, UnsupportedFormatError
from irdp_data.ingest_config import IngestConfig
from irdp_data.readers.base import Recording, TopicInfo

__all__ = ["KINDS", "TF_MSGTYPE", "StreamChoice", "select_streams"]

KINDS = ("camera", "wrench", "pose")
TF_MSGTYPE = "tf2_msgs/msg/TFMessage"
_COMMAND_WORDS = ("cmd", "command", "desired", "target", "goal")


@dataclass(frozen=True)
class StreamChoice:
    """The topics one recording's streams come from."""

    topics: dict[str, str]  # kind -> topic
    msgtypes: dict[str, str]  # kind -> message type
    notes: tuple[str, ...] = ()  # how an automatic choice was made, announced to the user


# --------------------------------------------------------------------------------------------
# Topics


def _is_command(topic: str) -> bool:
    name = topic.lower()
    return any(word in name for word in _COMMAND_WORDS)


def select_streams(recording: Recording, cfg: IngestConfig) -> StreamChoice:
    """Pick the camera / wrench / pose topics of a recording (by type, or as the config says)."""
    from irdp_data.messages import stream_kinds

    file = str(recording.path)
    topics = {t.name: t for t in recording.topics}
    kinds = {name: stream_kinds(t.msgtype) for name, t in topics.items()}
    wanted = [k for k in KINDS if not (k == "camera" and cfg.no_camera)]
    chosen: dict[str, str] = {}
    notes: list[str] = []
    for kind in wanted:
        explicit = getattr(cfg, f"{kind}_topic")
        of_kind = sorted(n for n, k in kinds.items() if kind in k and topics[n].count > 0)
        if explicit is not None:
            chosen[kind] = _check_explicit(kind, explicit, topics, kinds, of_kind, file)
            continue
        candidates = _pose_candidates(of_kind, topics, cfg, notes, file) if kind == "pose" else of_kind
        if not candidates:
            _refuse_missing(kind, topics, file)
        if len(candidates) > 1:
            raise AmbiguousStreamError(
                f"{len(candidates)} {kind} topics: {', '.join(candidates)}; choose one with --{kind}-topic", file=file
            )
        chosen[kind] = candidates[0]
    _check_chosen(chosen, topics, cfg, file)
    return StreamChoice(topics=chosen, msgtypes={k: topics[n].msgtype for k, n in chosen.items()}, notes=tuple(notes))


def _check_explicit(
    kind: str,
    explicit: str,
    topics: dict[str, TopicInfo],
    kinds: Mapping[str, Sequence[str]],
    of_kind: list[str],
    file: str,
) -> str:
    """The topic a --KIND-topic flag names, refused when absent or of another kind."""
    if explicit not in topics:
        raise MissingStreamError(
            f"no {kind} topic {explicit} in the recording (its {kind} topics: {of_kind or 'none'})",
            file=file,
            topic=explicit,
        )
    if kind not in kinds[explicit]:
        raise MissingStreamError(
            f"--{kind}-topic {explicit} has type {topics[explicit].msgtype}, not a {kind} type",
            file=file,
            topic=explicit,
        )
    return explicit


def _pose_candidates(
    of_kind: list[str], topics: dict[str, TopicInfo], cfg: IngestConfig, notes: list[str], file: str
) -> list[str]:
    """Pose topics to choose among: /tf only with a named TCP frame, measured over command topics."""
    tf = [n for n in of_kind if topics[n].msgtype == TF_MSGTYPE]
    # /tf carries many frames: it is a pose stream only when the TCP's child frame is named.
    tf_dynamic = [n for n in tf if n != "/tf_static"]  # static transforms are read with /tf
    candidates = tf_dynamic if (cfg.pose_child_frame and tf_dynamic) else [n for n in of_kind if n not in tf]
    if len(candidates) > 1:
        measured = [n for n in candidates if not _is_command(n)]
        if len(measured) == 1:
            passed = sorted(set(candidates) - set(measured))
            notes.append(f"pose: chose {measured[0]} (measured) over command topic(s) {', '.join(passed)}")
            candidates = measured
    if not candidates and tf:
        raise MissingStreamError(
            f"no pose topic; pose is only in {', '.join(tf)}: use --pose-topic {tf[0]} --pose-child-frame FRAME",
            file=file,
        )
    return candidates


def _refuse_missing(kind: str, topics: dict[str, TopicInfo], file: str) -> None:
    """No topic of `kind`: say whether foreign encodings are why, else list what there is."""
    foreign = sorted({t.encoding for t in topics.values() if not t.decodable})
    if foreign:
        raise UnsupportedFormatError(
            f"no {kind} stream in a ROS encoding; unsupported message encoding {', '.join(foreign)} "
            "(expected ROS 2 CDR or ROS 1)",
            file=file,
        )
    hint = " (use --no-camera for force-only recordings)" if kind == "camera" else ""
    have = ", ".join(f"{n} [{t.msgtype}]" for n, t in sorted(topics.items())) or "none"
    raise MissingStreamError(f"no {kind} stream{hint}; topics: {have}", file=file)


def _check_chosen(chosen: dict[str, str], topics: dict[str, TopicInfo], cfg: IngestConfig, file: str) -> None:
    """The chosen topics decode, and a /tf pose stream has its TCP frame named."""
    for name in chosen.values():
        if not topics[name].decodable:
            raise UnsupportedFormatError(
                f"unsupported message encoding {topics[name].encoding!r} (expected ROS 2 CDR or ROS 1)",
                file=file,
                topic=name,
            )
    if "pose" in chosen and topics[chosen["pose"]].msgtype == TF_MSGTYPE and not cfg.pose_child_frame:
        raise MissingStreamError(
            f"pose topic {chosen['pose']} is a TFMessage: name the TCP frame with --pose-child-frame", file=file
        )
