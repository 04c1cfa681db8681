"""The Zarr codecs of a dataset's arrays, as an array's zarr.json lists them (the store's zarr
calls pass the last of each): one place for the store and the raw-rate wrench group."""

from __future__ import annotations

from typing import Any

__all__ = ["IMAGE_CODECS", "ENDS_CODECS", "lowdim_codecs"]

# Images: one frame per chunk (a training window reads exactly its frames, an append never
# rewrites an old frame), lz4 because decoding speed matters more than size for training reads.
IMAGE_CODECS = (
    {"name": "bytes"},
    {
        "name": "blosc",
        "configuration": {"typesize": 1, "cname": "lz4", "clevel": 5, "shuffle": "noshuffle", "blocksize": 0},
    },
)
ENDS_CODECS = (
    {"name": "bytes", "configuration": {"endian": "little"}},
    {"name": "zstd", "configuration": {"level": 0, "checksum": False}},
)


def lowdim_codecs(itemsize: int) -> tuple[dict[str, Any], ...]:
    """Codecs of an array of numbers (not images): zstd with byte shuffling."""
    return (
        {"name": "bytes", "configuration": {"endian": "little"}},
        {
            "name": "blosc",
            "configuration": {"typesize": itemsize, "cname": "zstd", "clevel": 3, "shuffle": "shuffle", "blocksize": 0},
        },
    )
