"""Dataclass configurations loaded from YAML/TOML and overridden from the command line.

One way for every tool: `load_config(Cls, path, overrides)` where overrides are the flags the
user actually gave (None means "not given"). Unknown keys and wrong types are a ConfigError that
says what was expected and what was given.

The command line of a tool is written from its dataclasses, so no default is written twice:

    p = argparse.ArgumentParser(...)
    add_config_options(p)                                   # --config FILE, --set KEY=VALUE
    add_config_flags(p, EvalConfig, ["task", "trials"])     # a flag per field, help from its comment
    add_config_flags(p, InferenceConfig, ["mode"], section="inference")
    cfg = config_from_args(EvalConfig, p.parse_args())      # file -> --set -> the flags given

A field's flag is `--name-with-dashes` (a bool defaulting to True: `--no-name`), its help the
field's trailing comment (or `metadata["help"]`) followed by its default; `metadata` may also
name the `flag`, a `parse` function for types argparse cannot read (a size "WxH") and a `metavar`.
Flags not given leave the file's values alone (argparse.SUPPRESS).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import functools
import inspect
import io
import json
import math
import reprlib
import tokenize
import types
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from irdp_data.errors import ConfigError

__all__ = [
    "load_config",
    "config_to_dict",
    "config_yaml",
    "read_config_file",
    "save_config",
    "deep_merge",
    "set_overrides",
    "add_config_options",
    "add_config_flags",
    "flag_overrides",
    "config_from_args",
    "field_comments",
    "check_bounded",
]

T = TypeVar("T")


MAX_CONFIG_BYTES = 1 << 20  # a configuration file is a page of settings, not data
MAX_DEPTH = 16  # sections nest a level or two; deeper is refused before anything recurses on it
MAX_VALUES = 100_000  # every value counted as often as YAML aliases repeat it (an alias bomb expands past this)
_SHOWN_CHARS = 80  # how much of a refused value an error message quotes


def read_config_file(path: str | Path) -> dict[str, Any]:
    from irdp_data.source_files import file_kind

    path = Path(path)
    kind = file_kind(path)  # a FIFO or a device given as --config is refused, not read
    if kind != "file":
        raise ConfigError(
            f"{path}: config file not found"
            if kind == "missing"
            else f"{path}: expected a config file, got {'a folder' if kind == 'dir' else kind}"
        )
    if path.stat().st_size > MAX_CONFIG_BYTES:
        raise ConfigError(
            f"{path}: expected a config file of at most {MAX_CONFIG_BYTES} bytes, got {path.stat().st_size}"
        )
    import tomllib  # here, with PyYAML: ~15 ms of imports that a run without a config file skips

    import yaml

    text = path.read_text(errors="replace")
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else yaml.safe_load(text)
    except RecursionError:
        raise ConfigError(
            f"{path}: cannot parse config: nested too deeply (expected at most {MAX_DEPTH} levels)"
        ) from None
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as err:
        raise ConfigError(f"{path}: cannot parse config: {' '.join(str(err).split())}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    check_bounded(data, str(path))
    return data


def check_bounded(data: Any, where: str) -> None:
    """Refuse values nested deeper than MAX_DEPTH or holding more than MAX_VALUES values, before
    anything copies, merges or prints them. Walked without recursion and counted as expanded:
    YAML aliases share one object however often they are used (safe_load builds a bomb in the
    time its text takes to read), and a self-containing one never ends; both stop here."""
    count = 0
    stack: list[tuple[Any, int]] = [(data, 1)]
    while stack:
        value, depth = stack.pop()
        count += 1
        if count > MAX_VALUES:
            raise ConfigError(f"{where}: expected at most {MAX_VALUES} values (YAML aliases count each use), got more")
        if isinstance(value, (dict, list, tuple)):
            if depth > MAX_DEPTH:
                raise ConfigError(f"{where}: expected at most {MAX_DEPTH} levels of nesting, got more")
            items = value.items() if isinstance(value, dict) else enumerate(value)
            stack.extend((v, depth + 1) for _, v in items)


def _shown(value: Any) -> str:
    """A refused value as an error message quotes it: its repr, cut short."""
    short = reprlib.Repr()
    short.maxlevel, short.maxstring, short.maxother = 3, _SHOWN_CHARS, _SHOWN_CHARS
    text = short.repr(value)
    return text if len(text) <= _SHOWN_CHARS else text[: _SHOWN_CHARS - 3] + "..."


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
        raise ConfigError(f"{cls_name}.{name}: expected {tp}, got {_shown(value)}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{cls_name}.{name}: expected one of {list(args)}, got {_shown(value)}")
        return value
    if dataclasses.is_dataclass(tp) and isinstance(value, dict):
        return _from_dict(tp, value)
    if origin in (list, tuple) and isinstance(value, (list, tuple)):
        return _coerce_items(cls_name, name, tp, value)
    if origin is dict and isinstance(value, dict):
        return dict(value)
    if tp is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        if not math.isfinite(float(value)):
            raise ConfigError(f"{cls_name}.{name}: expected a finite number, got {value}")
        return float(value)
    if tp is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if tp in (str, bool) and isinstance(value, tp):
        return value
    if tp is Any:
        return value
    raise ConfigError(f"{cls_name}.{name}: expected {getattr(tp, '__name__', tp)}, got {_shown(value)}")


def _coerce_items(cls_name: str, name: str, tp: Any, value: list[Any] | tuple[Any, ...]) -> Any:
    """A list or tuple field: each item coerced; a fixed-size tuple (`tuple[int, int]`) also
    checked for its length."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple and args and args[-1] is not Ellipsis:
        if len(value) != len(args):
            raise ConfigError(f"{cls_name}.{name}: expected {len(args)} values, got {_shown(value)}")
        return tuple(_coerce(cls_name, name, arg, v) for arg, v in zip(args, value, strict=True))
    inner = args[0] if args else Any
    items = [_coerce(cls_name, name, inner, v) for v in value]
    return tuple(items) if origin is tuple else items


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
    check_bounded(data, cls.__name__)  # also what comes from a dataset's or a checkpoint's JSON
    return _from_dict(cls, data)


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """JSON-safe dict of a (nested) dataclass config."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


def config_yaml(cfg: Any) -> str:
    """The whole (nested) dataclass config as YAML, fields in declaration order: a valid config file."""
    import yaml

    return yaml.safe_dump(config_to_dict(cfg), sort_keys=False)


def save_config(cfg: Any, path: str | Path) -> None:
    Path(path).write_text(config_yaml(cfg))


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`over` on top of `base`, section by section (nested dicts merge, everything else replaces)."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def set_overrides(items: Sequence[str]) -> dict[str, Any]:
    """`--set` items "section.key=value" (or "key=value"; values in YAML syntax) -> nested dict."""
    out: dict[str, Any] = {}
    if items:
        import yaml
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key or "" in key.split("."):
            raise ConfigError(f"--set: expected SECTION.KEY=VALUE or KEY=VALUE, got {_shown(item)}")
        node = out
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set: {key!r} sets a key inside a value given by another --set")
        try:
            node[leaf] = yaml.safe_load(value)
        except RecursionError:
            raise ConfigError(f"--set {key}: nested too deeply (expected at most {MAX_DEPTH} levels)") from None
        except yaml.YAMLError as err:
            raise ConfigError(f"--set {_shown(item)}: cannot parse the value: {' '.join(str(err).split())}") from None
        check_bounded(node[leaf], f"--set {key}")
    return out


# --------------------------------------------------------------------------------------------
# The command line written from the dataclasses


def add_config_options(parser: argparse.ArgumentParser, sections: str = "") -> None:
    """--config FILE and --set KEY=VALUE, the same on every tool."""
    where = f" ({sections})" if sections else ""
    parser.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help=f"YAML/TOML file of settings{where}; the flags and --set override it",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one setting (YAML syntax; section.key inside a section), repeatable",
    )


@functools.cache
def field_comments(cls: type) -> dict[str, str]:
    """The trailing `# comment` of each field of a dataclass, from its source (empty if unavailable)."""
    try:
        source = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    names = {f.name for f in dataclasses.fields(cls)}
    out: dict[str, str] = {}
    line: list[tokenize.TokenInfo] = []
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type in (tokenize.NEWLINE, tokenize.ENDMARKER):  # the end of a logical line
            words = [t for t in line if t.type not in (tokenize.COMMENT, tokenize.NL)]
            comments = [t.string.lstrip("#").strip() for t in line if t.type == tokenize.COMMENT]
            if len(words) > 1 and words[0].string in names and words[1].string == ":" and comments:
                out[words[0].string] = " ".join(comments)
            line = []
        elif tok.type == tokenize.NL and all(t.type == tokenize.COMMENT for t in line):
            line = []  # a comment on a line of its own belongs to no field
        elif tok.type not in (tokenize.INDENT, tokenize.DEDENT):
            line.append(tok)
    return out


_DEST = "config:"  # marks the argparse destinations of config fields among a tool's other flags


def _dest(section: str | None, name: str) -> str:
    return f"{_DEST}{section}.{name}" if section else f"{_DEST}{name}"


def _show_default(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, (list, tuple)):
        return ",".join(map(str, value))
    return str(value) if value != "" else "''"


def add_config_flags(
    parser: argparse.ArgumentParser | Any,
    cls: type,
    names: Sequence[str] | None = None,
    section: str | None = None,
    default_note: str | None = None,
) -> None:
    """A flag for each field of `cls` in `names` (default: every field), into `section` of the config.
    `default_note` replaces the shown default where a layer below the flags decides it (a preset)."""
    hints = typing.get_type_hints(cls)
    comments = field_comments(cls)
    by_name = {f.name: f for f in dataclasses.fields(cls)}
    for name in names if names is not None else list(by_name):
        f = by_name[name]
        meta, tp = f.metadata, hints[name]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        text = meta.get("help") or comments.get(name, "")
        kwargs: dict[str, Any] = {"dest": _dest(section, name), "default": argparse.SUPPRESS}
        if tp is bool:
            flag = meta.get("flag") or ("--no-" if default else "--") + name.replace("_", "-")
            kwargs.update(action="store_const", const=not default)
            kwargs["help"] = text
        else:
            flag = meta.get("flag") or "--" + name.replace("_", "-")
            metavar = meta.get("metavar") or flag.lstrip("-").upper().replace("-", "_")
            kwargs.update(type=meta.get("parse") or _scalar_type(cls, name, tp), metavar=metavar)
            choices = _choices(tp)
            if choices:
                kwargs.update(choices=choices, metavar=meta.get("metavar") or "{" + ",".join(map(str, choices)) + "}")
            shown = "required" if meta.get("required") else f"default: {default_note or _show_default(default)}"
            kwargs["help"] = f"{text} ({shown})"
        parser.add_argument(flag, **kwargs)


def _choices(tp: Any) -> list[Any] | None:
    if typing.get_origin(tp) is typing.Literal:
        return list(typing.get_args(tp))
    return None


def _scalar_type(cls: type, name: str, tp: Any) -> Callable[[str], Any]:
    """The argparse type of a field: int / float / str, or the one non-None member of an Optional."""
    if typing.get_origin(tp) is typing.Literal:
        return type(typing.get_args(tp)[0])
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(members) == 1:
            return _scalar_type(cls, name, members[0])
    if tp in (int, float, str):
        return tp
    raise TypeError(f"{cls.__name__}.{name}: a {tp} field needs metadata['parse'] to be a flag")


def flag_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The flags of `add_config_flags` the user gave, as a nested dict ({section: {name: value}})."""
    out: dict[str, Any] = {}
    for dest, value in vars(args).items():
        if not dest.startswith(_DEST):
            continue
        *parents, leaf = dest.removeprefix(_DEST).split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return out


def config_from_args(cls: type[T], args: argparse.Namespace, extra: dict[str, Any] | None = None) -> T:
    """--config FILE, then --set, then `extra` (hand-made overrides), then the flags given; validated."""
    data = read_config_file(args.config) if getattr(args, "config", None) else {}
    data = deep_merge(data, set_overrides(getattr(args, "set", [])))
    data = deep_merge(data, extra or {})
    data = deep_merge(data, flag_overrides(args))
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.metadata.get("required") and f.name not in data:
            flag = f.metadata.get("flag") or "--" + f.name.replace("_", "-")
            raise ConfigError(f"{flag}: required (or `{f.name}:` in --config)")
    check_bounded(data, cls.__name__)
    return _from_dict(cls, data)
