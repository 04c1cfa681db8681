"""Which episodes of a dataset a command works on: `--episodes 0-9,12`, `--task`, `--success-only`.

Shared by `irdp-train` and the dataset operations (`irdp-data filter / remove`), so a selection
means the same everywhere. Pure functions over the episodes' provenance (`attrs["episodes"]`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from irdp_data.errors import ConfigError

__all__ = ["Selection", "parse_episode_spec", "select_episodes", "tasks_of", "refuse_mixed_tasks"]


@dataclass(frozen=True)
class Selection:
    """A subset of episodes; an empty selection (all None / False) means every episode."""

    episodes: str | None = None  # "0-9,12": indices and inclusive ranges; negative counts from the end
    task: str | None = None  # one task label, or several separated by commas
    success_only: bool = False  # keep only episodes labelled success=true

    @property
    def empty(self) -> bool:
        return not self.episodes and not self.task and not self.success_only

    def describe(self) -> str:
        parts = [f"episodes {self.episodes}"] if self.episodes else []
        parts += [f"task {self.task}"] if self.task else []
        parts += ["success only"] if self.success_only else []
        return ", ".join(parts) or "all episodes"


def parse_episode_spec(spec: str, n_episodes: int) -> list[int]:
    """'0-9,12,-1' -> sorted unique indices, each checked against `n_episodes`."""
    chosen: set[int] = set()
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            continue
        try:
            if "-" in part[1:]:  # a range (a leading '-' alone is a negative index)
                cut = part.index("-", 1)
                lo, hi = int(part[:cut]), int(part[cut + 1 :])
                lo, hi = (lo % n_episodes if lo < 0 else lo), (hi % n_episodes if hi < 0 else hi)
                if hi < lo:
                    raise ConfigError(f"--episodes: range {part!r} runs backwards")
                items = range(lo, hi + 1)
            else:
                items = range(int(part), int(part) + 1)
        except ValueError:
            raise ConfigError(f"--episodes: expected indices and ranges such as 0-9,12, got {spec!r}") from None
        for i in items:
            if not -n_episodes <= i < n_episodes:
                raise ConfigError(
                    f"--episodes: episode {i} out of range, the dataset has {n_episodes} (0-{n_episodes - 1})"
                )
            chosen.add(i % n_episodes)
    if not chosen:
        raise ConfigError(f"--episodes: expected indices and ranges such as 0-9,12, got {spec!r}")
    return sorted(chosen)


def select_episodes(episodes: Sequence[dict[str, Any]], selection: Selection) -> list[int]:
    """Indices of the episodes (provenance dicts, in dataset order) the selection keeps; refused
    with the labels there are when a task matches nothing."""
    n = len(episodes)
    chosen = parse_episode_spec(selection.episodes, n) if selection.episodes else list(range(n))
    if selection.task:
        wanted = {t.strip() for t in selection.task.split(",") if t.strip()}
        present = tasks_of(episodes)
        unknown = sorted(wanted - set(present))
        if unknown:
            raise ConfigError(
                f"--task: no episode has task {', '.join(unknown)}; the dataset has {_fmt_tasks(present)}"
            )
        chosen = [i for i in chosen if episodes[i].get("task") in wanted]
    if selection.success_only:
        chosen = [i for i in chosen if episodes[i].get("success") is True]
    return chosen


def tasks_of(episodes: Sequence[dict[str, Any]], indices: Sequence[int] | None = None) -> dict[str | None, int]:
    """Episodes per task label (None: unlabelled), in first-seen order."""
    counts: dict[str | None, int] = {}
    for i in range(len(episodes)) if indices is None else indices:
        task = episodes[i].get("task") or None
        counts[task] = counts.get(task, 0) + 1
    return counts


def _fmt_tasks(counts: dict[str | None, int]) -> str:
    return ", ".join(f"{t if t is not None else '(no task label)'} ({n} episodes)" for t, n in counts.items())


def refuse_mixed_tasks(episodes: Sequence[dict[str, Any]], indices: Sequence[int], what: str) -> None:
    """A policy without task conditioning must learn one task: several labels among the chosen
    episodes (unlabelled ones count as their own) are refused, naming them."""
    counts = tasks_of(episodes, indices)
    if len(counts) > 1:
        raise ConfigError(
            f"{what}: the selected episodes hold several tasks: {_fmt_tasks(counts)}; choose one with "
            "--task NAME (or --any-task to train one unconditioned policy on all of them)"
        )
