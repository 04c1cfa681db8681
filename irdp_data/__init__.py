"""irdp_data: recordings (MCAP, ROS 2 bags, ROS 1 bags) to synchronized Zarr datasets.

    from irdp_data import open_dataset
    ds = open_dataset("flip.zarr")
    ep = ds.episode(0)  # dict of numpy arrays, one row per 10 Hz step

`open_dataset` is loaded on first use, so `import irdp_data` imports nothing else (not even
numpy or typing): every tool's `--help` starts fast.
"""

from __future__ import annotations

TYPE_CHECKING = False  # typing.TYPE_CHECKING without importing typing
if TYPE_CHECKING:
    from irdp_data.store import Dataset, open_dataset

__all__ = ["Dataset", "__version__", "open_dataset"]
__version__ = "0.1.0"

_LAZY = {"open_dataset": "irdp_data.store", "Dataset": "irdp_data.store"}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'irdp_data' has no attribute {name!r}")
