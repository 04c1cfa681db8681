"""The ingest package's public names resolve (it loads its stages on first use)."""

from __future__ import annotations

import irdp_data.ingest


def test_the_package_reexports_its_public_names():
    for name in irdp_data.ingest.__all__:
        assert getattr(irdp_data.ingest, name) is not None
    assert irdp_data.ingest.ingest_file.__module__ == "irdp_data.ingest.pipeline"
