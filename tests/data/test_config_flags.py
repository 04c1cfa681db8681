"""The command line written from a dataclass (irdp_data/config.py): flags, help, file -> --set -> flags."""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from typing import Literal

import pytest

from irdp_data.config import add_config_flags, add_config_options, config_from_args, field_comments
from irdp_data.errors import ConfigError


def _pair(text: str) -> tuple[int, int]:
    w, _, h = text.partition("x")
    return int(w), int(h)


@dataclass
class Inner:
    speed_m_s: float = 0.5  # how fast, in m/s
    kind: Literal["a", "b"] = "a"  # which kind


@dataclass
class Outer:
    name: str = field(default="", metadata={"required": True})  # what to call it
    # a comment on its own line
    count: int = 3  # how many
    size: tuple[int, int] | None = field(
        default=None,
        metadata={"parse": _pair, "metavar": "WxH"},  # a comment inside the call
    )  # the size WIDTHxHEIGHT
    limit_s: float | None = field(default=2.0, metadata={"flag": "--limit"})  # time limit in s
    plots: bool = field(default=True, metadata={"help": "skip the plots"})  # write plots
    verbose: bool = False  # say more
    inner: Inner = field(default_factory=Inner)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tool")
    p.add_argument("--out", default="o")
    add_config_options(p)
    add_config_flags(p, Outer, ["name", "count", "size", "limit_s", "plots", "verbose"])
    add_config_flags(p, Inner, section="inner")
    return p


def test_help_is_the_field_comment_with_its_default() -> None:
    text = " ".join(_parser().format_help().split())
    assert "--count COUNT how many (default: 3)" in text
    assert "--speed-m-s SPEED_M_S how fast, in m/s (default: 0.5)" in text
    assert "--kind {a,b} which kind (default: a)" in text
    assert "--limit LIMIT time limit in s (default: 2.0)" in text
    assert "--name NAME what to call it (required)" in text
    assert "--no-plots skip the plots" in text and "--verbose say more" in text
    assert field_comments(Outer)["size"] == "a comment inside the call the size WIDTHxHEIGHT"
    assert field_comments(Outer)["count"] == "how many" and "inner" not in field_comments(Outer)


def test_file_then_set_then_flags(tmp_path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("name: from-file\ncount: 5\nlimit_s: 9\ninner:\n  speed_m_s: 0.1\n  kind: b\n")
    args = _parser().parse_args(["--config", str(f), "--set", "count=6", "--set", "inner.speed_m_s=0.2"])
    assert config_from_args(Outer, args) == Outer(name="from-file", count=6, limit_s=9.0, inner=Inner(0.2, "b"))
    args = _parser().parse_args(
        ["--config", str(f), "--set", "count=6", "--count", "7", "--size", "4x3", "--no-plots", "--kind", "a"]
    )
    cfg = config_from_args(Outer, args)
    assert (cfg.count, cfg.size, cfg.plots, cfg.verbose, cfg.inner) == (7, (4, 3), False, False, Inner(0.1, "a"))
    # flags not given leave the defaults: nothing is written into the namespace for them
    cfg = config_from_args(Outer, _parser().parse_args(["--name", "n"]))
    assert cfg == Outer(name="n") and vars(_parser().parse_args(["--name", "n"]))["out"] == "o"


def test_bad_settings_are_one_line_config_errors(tmp_path) -> None:
    with pytest.raises(ConfigError, match="--name: required"):
        config_from_args(Outer, _parser().parse_args([]))
    with pytest.raises(ConfigError, match=r"Outer.count: expected int, got 'many'"):
        config_from_args(Outer, _parser().parse_args(["--name", "n", "--set", "count=many"]))
    with pytest.raises(ConfigError, match=r"Inner: unknown keys \['speed'\]"):
        config_from_args(Outer, _parser().parse_args(["--name", "n", "--set", "inner.speed=1"]))
    with pytest.raises(ConfigError, match="--set: expected SECTION.KEY=VALUE"):
        config_from_args(Outer, _parser().parse_args(["--name", "n", "--set", "count"]))
    with pytest.raises(ConfigError, match="config file not found"):
        config_from_args(Outer, _parser().parse_args(["--config", str(tmp_path / "none.yaml")]))
    with pytest.raises(SystemExit):  # argparse itself refuses a value outside the Literal
        _parser().parse_args(["--kind", "c"])
