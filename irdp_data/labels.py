"""Episode labels: `task`, `success`, `tags` (docs/dataset.md, "Labels"). Pure functions, no I/O.

Where they come from, in order (a later source overrides an earlier one; tags accumulate):
  1. a recording's metadata records (MCAP metadata, or a bag's JSON sidecars; both arrive as
     `Recording.metadata`, name -> {key: str}): the sim's `irdp_sim` record first, then any other
     record that has a `task`, `success` or `tags` key (records in name order);
  2. what the user gave at ingest (`--task`, `--success`, `--tag`).
A label nobody gave is None (task, success) or [] (tags).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from typing import Any

from irdp_data.errors import ConfigError

__all__ = ["LABEL_KEYS", "labels_from_metadata", "merge_labels", "parse_success", "episode_labels", "parse_tags"]

LABEL_KEYS = ("task", "success", "tags")
_TRUE = {"true", "1", "yes", "y", "success", "succeeded", "ok"}
_FALSE = {"false", "0", "no", "n", "failure", "failed", "fail"}


def parse_success(value: Any) -> bool | None:
    """'true' / 'false' (and the usual spellings) -> bool; '' or None -> None."""
    if value is None or isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if not text:
        return None
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    raise ConfigError(f"success: expected true or false, got {value!r}")


def parse_tags(value: Any) -> list[str]:
    """A JSON list, a comma-separated string or a list -> stripped, non-empty tags in order."""
    if value is None:
        return []
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            try:
                value = json.loads(text)
            except ValueError:
                value = text.strip("[]").split(",")
        else:
            value = text.split(",")
    return [str(t).strip() for t in value if str(t).strip()]


def labels_from_metadata(metadata: Mapping[str, Mapping[str, str]]) -> dict[str, Any]:
    """The labels a recording's metadata records carry (`irdp_sim` first, then the rest by name)."""
    names = sorted(metadata, key=lambda n: (n != "irdp_sim", n))
    found: dict[str, Any] = {"task": None, "success": None, "tags": []}
    for name in names:
        record = metadata[name]
        if not any(k in record for k in LABEL_KEYS):
            continue
        given = {
            "task": (record.get("task") or "").strip() or None,
            "success": _lenient_success(record.get("success")),
            "tags": parse_tags(record.get("tags")),
        }
        found = merge_labels(found, given)
    return found


def _lenient_success(value: Any) -> bool | None:
    """A recorder's `success` that is neither true nor false (e.g. 'unknown') is no label."""
    try:
        return parse_success(value)
    except ConfigError:
        return None


def merge_labels(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """`over`'s task / success where given; tags of both, without repeats."""
    tags = list(base.get("tags") or [])
    tags += [t for t in over.get("tags") or [] if t not in tags]
    return {
        "task": over.get("task") if over.get("task") is not None else base.get("task"),
        "success": over.get("success") if over.get("success") is not None else base.get("success"),
        "tags": tags,
    }


def episode_labels(
    metadata: Mapping[str, Mapping[str, str]], task: str | None, success: bool | None, tags: Iterable[str]
) -> dict[str, Any]:
    """An episode's labels: the recording's, then those given at ingest."""
    return merge_labels(labels_from_metadata(metadata), {"task": task or None, "success": success, "tags": list(tags)})
