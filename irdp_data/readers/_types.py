"""Message types from the definitions embedded in a recording, registered with rosbags' typesys.

All connections share one typestore; a connection whose definition of a type conflicts with an
earlier one (two versions of a custom message in one bag) gets a typestore of its own. A
connection without an embedded definition falls back to the standard types of its ROS version.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rosbags.interfaces import MessageDefinitionFormat, Nodetype
from rosbags.typesys import Stores, TypesysError, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from irdp_data.messages import FIELDS_READ
from irdp_data.readers._fastcdr import FastParser, fast_parser

__all__ = ["Deserializer", "TypeRegistry"]

Deserializer = Callable[[Any], Any]  # raw bytes -> message object
_IDL_SEP = "=" * 80 + "\n"


def _parse(fmt: MessageDefinitionFormat, text: str, msgtype: str) -> dict[str, Any]:
    if fmt == MessageDefinitionFormat.MSG:
        return dict(get_types_from_msg(text, msgtype))
    typs: dict[str, Any] = {}
    if text.startswith(f"{_IDL_SEP}IDL: "):
        for part in text.split(_IDL_SEP)[1:]:
            _, idl = part.split("\n", 1)
            typs.update(get_types_from_idl(idl))
    else:
        typs.update(get_types_from_idl(text))
    return typs


@dataclass
class _Pending:
    key: Any
    msgtype: str
    typs: dict[str, Any] | None  # None: use the standard store
    error: str | None = None


def _has_field(fielddefs: dict[str, Any], msgtype: str, path: str) -> bool:
    """Whether `msgtype` has the dotted field `path` (through nested types and sequences)."""
    for name in path.split("."):
        entries = dict(fielddefs[msgtype][1]) if msgtype in fielddefs else {}
        if name not in entries:
            return False
        node = entries[name]
        while node[0] in (Nodetype.SEQUENCE, Nodetype.ARRAY):  # look into the elements
            node = node[1][0]
        msgtype = node[1] if node[0] == Nodetype.NAME else ""
    return True


class TypeRegistry:
    """Collects connection definitions, then hands out one deserializer per connection."""

    def __init__(self, ros1: bool) -> None:
        self._ros1 = ros1
        self._pending: list[_Pending] = []
        self._deser: dict[Any, Deserializer] = {}
        self._errors: dict[Any, str] = {}
        self._fast: dict[Any, FastParser] = {}

    def add(self, key: Any, msgtype: str, fmt: MessageDefinitionFormat, text: str) -> None:
        """Register a connection's definition (parsed now, compiled in `build`)."""
        if fmt == MessageDefinitionFormat.NONE or not text.strip():
            self._pending.append(_Pending(key, msgtype, None))
            return
        try:
            self._pending.append(_Pending(key, msgtype, _parse(fmt, text, msgtype)))
        except (TypesysError, ValueError, IndexError) as err:
            self._pending.append(_Pending(key, msgtype, None, f"cannot parse its embedded definition ({err})"))

    def build(self) -> None:
        shared: dict[str, Any] = {}
        own: list[_Pending] = []
        standard: list[_Pending] = []
        for p in self._pending:
            if p.error is not None:
                self._errors[p.key] = p.error
            elif p.typs is None:
                standard.append(p)
            elif any(name in shared and shared[name] != fields for name, fields in p.typs.items()):
                own.append(p)
            else:
                shared.update(p.typs)
        store = self._store(shared)
        own_ids = {id(p) for p in own}
        for p in self._pending:
            if p.error is None and p.typs is not None and id(p) not in own_ids:
                self._bind(p, store)
        for p in own:
            self._bind(p, self._store(p.typs or {}))
        if standard:
            base = get_typestore(Stores.ROS1_NOETIC if self._ros1 else Stores.ROS2_HUMBLE)
            for p in standard:
                if p.msgtype in base.fielddefs:
                    self._bind(p, base)
                else:
                    self._errors[p.key] = "the recording embeds no definition of this type"
        self._pending.clear()

    @staticmethod
    def _store(typs: dict[str, Any]) -> Typestore:
        store = get_typestore(Stores.EMPTY)
        if typs:
            store.register(typs)
        return store

    def _bind(self, p: _Pending, store: Typestore) -> None:
        if p.msgtype not in store.fielddefs:
            self._errors[p.key] = "its embedded definition does not define this type"
            return
        msgtype = p.msgtype
        missing = [path for path in FIELDS_READ.get(msgtype, ()) if not _has_field(store.fielddefs, msgtype, path)]
        if missing:
            fields = ", ".join(name for name, _ in store.fielddefs[msgtype][1])
            self._errors[p.key] = (
                f"its embedded definition lacks the field {missing[0]} (it has {fields or 'no fields'})"
            )
            return
        if self._ros1:
            des = store.deserialize_ros1
        else:
            des = store.deserialize_cdr
            if (fast := fast_parser(store.fielddefs, msgtype)) is not None:
                self._fast[p.key] = fast
        self._deser[p.key] = lambda raw, _d=des, _t=msgtype: _d(raw, _t)

    def deserializer(self, key: Any) -> Deserializer | None:
        return self._deser.get(key)

    def fast(self, key: Any) -> FastParser | None:
        """A struct-based parser for a standard high-rate type on this connection, or None."""
        return self._fast.get(key)

    def error(self, key: Any) -> str | None:
        """Why a connection cannot be decoded, or None."""
        return self._errors.get(key)
