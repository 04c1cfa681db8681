"""irdp_data is the ground floor: none of its modules, nor `irdp-data --help`, loads torch or irdp_model."""

from __future__ import annotations

import json
import os
import subprocess
import sys

_UPPER_FLOORS = ("torch", "irdp_model")

_IMPORT_EVERY_MODULE = """
import importlib, json, pkgutil, sys
import irdp_data
names = [m.name for m in pkgutil.walk_packages(irdp_data.__path__, "irdp_data.")]
for name in names:
    importlib.import_module(name)
print(json.dumps({"modules": names, "loaded": sorted(sys.modules)}))
"""

_CLI_HELP = """
import contextlib, io, json, sys
from irdp_data.cli import main
with contextlib.redirect_stdout(io.StringIO()) as out:
    try:
        main(["--help"])
    except SystemExit:
        pass
print(json.dumps({"help": out.getvalue(), "loaded": sorted(sys.modules)}))
"""


def _run(code: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env={**os.environ}, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def _upper(loaded: list[str]) -> list[str]:
    return [m for m in loaded if m.split(".")[0] in _UPPER_FLOORS]


def test_no_irdp_data_module_loads_torch_or_irdp_model():
    found = _run(_IMPORT_EVERY_MODULE)
    assert {"irdp_data.ingest.pipeline", "irdp_data.store", "irdp_data.readers.base"} <= set(found["modules"])
    assert _upper(found["loaded"]) == []


def test_irdp_data_help_loads_torch_or_irdp_model_nowhere():
    found = _run(_CLI_HELP)
    assert "ingest" in found["help"] and "viz" in found["help"]
    assert _upper(found["loaded"]) == []


def test_the_check_sees_an_upper_floor_when_one_loads():
    found = _run("import json, sys, irdp_model.windows; print(json.dumps({'loaded': sorted(sys.modules)}))")
    assert {"torch", "irdp_model"} <= set(_upper(found["loaded"]))
