"""The console scripts' entry points. Each tool's module is imported here, inside the shared error
guard, so that a tool whose install extra is missing says which one in a line instead of a
traceback (`irdp-train` without torch: "pip install 'irdp[train]'")."""

from __future__ import annotations

import importlib

from irdp_data.cli_runner import guarded

__all__ = ["train", "serve", "sim", "evaluate", "probe"]


def _launch(module: str) -> int:
    return guarded(lambda: importlib.import_module(module).main())


def train() -> int:
    return _launch("irdp_model.train")


def serve() -> int:
    return _launch("irdp_model.serve")


def sim() -> int:
    return _launch("pipelines.sim.cli")


def evaluate() -> int:
    return _launch("pipelines.evaluate")


def probe() -> int:
    return _launch("pipelines.probe")
