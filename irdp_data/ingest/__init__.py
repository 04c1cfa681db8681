"""Recordings to a synchronized Zarr dataset, one episode per input (`irdp-data ingest`)."""

from irdp_data.ingest.pipeline import *  # noqa: F403  (the module's __all__; split into stages next)
from irdp_data.ingest.pipeline import __all__, __doc__  # noqa: F401
