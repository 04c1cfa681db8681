"""What a notebook user types first: `from irdp_data import open_dataset`, and a light import."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
from recording_factory import write_recording

from irdp_data.ingest import ingest_file
from irdp_data.ingest_config import IngestConfig
from irdp_data.store import DatasetWriter

README = Path(__file__).resolve().parents[2] / "README.md"


def _ingest_one(tmp_path: Path, name: str) -> None:
    rec = tmp_path / "r.mcap"
    write_recording(rec, duration_s=1.0)
    with DatasetWriter(tmp_path / name) as w:
        ingest_file(rec, w, IngestConfig(), progress=False)


def test_open_dataset_from_the_package_reads_an_ingested_recording(tmp_path):
    _ingest_one(tmp_path, "d.zarr")

    from irdp_data import Dataset, open_dataset

    ds = open_dataset(tmp_path / "d.zarr")
    assert isinstance(ds, Dataset) and ds.n_episodes == 1
    ep = ds.episode(0)
    assert ep["wrench_world"].shape == (ds.n_steps, 6) and np.isfinite(ep["virtual_target"]).all()


def test_importing_the_package_loads_neither_numpy_nor_zarr():
    code = "import sys, irdp_data; print(sorted(m for m in ('numpy', 'zarr', 'torch') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_readmes_python_snippet_runs(tmp_path, monkeypatch, capsys):
    snippet = re.search(r"## From Python\n\n```python\n(.*?)```", README.read_text(), re.S)
    assert snippet, "README.md has no python snippet under 'From Python'"
    _ingest_one(tmp_path, "lab.zarr")  # the snippet's dataset name
    monkeypatch.chdir(tmp_path)
    exec(compile(snippet.group(1), "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "wrench_world" in out and "r.mcap" in out
