"""Dataclass configurations loaded from YAML/TOML and overridden from the command line.

One way for every tool: `load_config(Cls, path, overrides)` where overrides are the flags the
user actually gave (None means "not given"). Unknown keys and wrong types are a ConfigError that
says what was expected and what was given.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from irdp_data.errors import ConfigError

__all__ = ["load_config", "config_to_dict", "config_yaml", "read_config_file", "save_config"]

T = TypeVar("T")


def read_config_file(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    text = path.read_text()
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else yaml.safe_load(text)
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as err:
        raise ConfigError(f"{path}: cannot parse config: {' '.join(str(err).split())}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def _coerce(cls_name: str, name: str, tp: Any, value: Any) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if value is None:
        if type(None) in args or tp is Any:
            return None
        raise ConfigError(f"{cls_name}.{name}: expected {tp}, got None")
    if origin in (typing.Union, types.UnionType):
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(cls_name, name, arg, value)
            except ConfigError:
                continue
        raise ConfigError(f"{cls_name}.{name}: expected {tp}, got {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{cls_name}.{name}: expected one of {list(args)}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp) and isinstance(value, dict):
        return _from_dict(tp, value)
    if origin in (list, tuple) and isinstance(value, (list, tuple)):
        inner = args[0] if args else Any
        items = [_coerce(cls_name, name, inner, v) for v in value] if inner is not Ellipsis else list(value)
        return tuple(items) if origin is tuple else items
    if origin is dict and isinstance(value, dict):
        return dict(value)
    if tp is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if tp is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if tp in (str, bool) and isinstance(value, tp):
        return value
    if tp is Any:
        return value
    raise ConfigError(f"{cls_name}.{name}: expected {getattr(tp, '__name__', tp)}, got {value!r}")


def _from_dict(cls: type[T], data: dict[str, Any]) -> T:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown keys {unknown}; expected some of {sorted(fields)}")
    kwargs = {k: _coerce(cls.__name__, k, hints[k], v) for k, v in data.items()}
    return cls(**kwargs)


def load_config(cls: type[T], path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> T:
    """File values, then overrides (keys whose value is None are ignored), validated by the dataclass."""
    data = read_config_file(path) if path else {}
    for key, value in (overrides or {}).items():
        if value is not None:
            data[key] = value
    return _from_dict(cls, data)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """JSON-safe dict of a (nested) dataclass config."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


def config_yaml(cfg: Any) -> str:
    """The whole (nested) dataclass config as YAML, fields in declaration order: a valid config file."""
    return yaml.safe_dump(config_to_dict(cfg), sort_keys=False)


def save_config(cfg: Any, path: str | Path) -> None:
    Path(path).write_text(config_yaml(cfg))
