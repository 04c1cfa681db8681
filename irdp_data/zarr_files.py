"""Zarr v3 documents and chunks for a new dataset, made without loading zarr.

zarr's imports take ~0.15 s of one core, and of the GIL, which the ingest's reading and decoding
threads need at the same time: on a one-minute recording that is an eighth of the ingest. A new
dataset is private until its first commit (store.py), so its files can be written directly, as
zarr-python 3 writes them (tests/data/test_store_direct.py compares every document and chunk).
Only what the store's own arrays use: regular chunk grids, the "default" chunk key encoding,
little-endian bytes, blosc and zstd.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import numpy as np

__all__ = [
    "ENDS_CODECS",
    "IMAGE_CODECS",
    "array_document",
    "chunk_key",
    "compressor",
    "encode_chunks",
    "group_document",
    "lowdim_codecs",
]

# The store's codecs, as an array's zarr.json lists them; its zarr calls pass the last of each.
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
_SHUFFLE = {"noshuffle": 0, "shuffle": 1, "bitshuffle": 2}


def lowdim_codecs(itemsize: int) -> tuple[dict[str, Any], ...]:
    return (
        {"name": "bytes", "configuration": {"endian": "little"}},
        {
            "name": "blosc",
            "configuration": {"typesize": itemsize, "cname": "zstd", "clevel": 3, "shuffle": "shuffle", "blocksize": 0},
        },
    )


def _dumps(document: dict[str, Any]) -> bytes:
    return json.dumps(document, indent=2, allow_nan=True).encode()  # zarr's json_indent and NaN rule


def group_document(attrs: dict[str, Any]) -> bytes:
    return _dumps({"attributes": attrs, "zarr_format": 3, "node_type": "group"})


def array_document(
    shape: tuple[int, ...], dtype: np.dtype, chunks: tuple[int, ...], codecs: tuple[dict[str, Any], ...], separator: str
) -> bytes:
    fill: int | float = 0.0 if dtype.kind == "f" else 0
    return _dumps(
        {
            "shape": list(shape),
            "data_type": dtype.name,
            "chunk_grid": {"name": "regular", "configuration": {"chunk_shape": list(chunks)}},
            "chunk_key_encoding": {"name": "default", "configuration": {"separator": separator}},
            "fill_value": fill,
            "codecs": list(codecs),
            "attributes": {},
            "zarr_format": 3,
            "node_type": "array",
            "storage_transformers": [],
        }
    )


def chunk_key(index: tuple[int, ...], separator: str) -> str:
    """The "default" encoding's key of a chunk: c.17.0.0.0 (or c/17/0/0/0)."""
    return separator.join(["c", *map(str, index)])


def compressor(codecs: tuple[dict[str, Any], ...]) -> Any:
    """The numcodecs codec zarr builds from the array's last codec."""
    spec = codecs[-1]
    config = dict(spec["configuration"])
    if spec["name"] == "blosc":
        from numcodecs import Blosc

        return Blosc.from_config({**config, "shuffle": _SHUFFLE[config["shuffle"]]})
    from numcodecs import Zstd

    return Zstd.from_config(config)


def encode_chunks(
    rows: np.ndarray, chunk_rows: int, codecs: tuple[dict[str, Any], ...], separator: str
) -> Iterator[tuple[str, bytes]]:
    """(key, bytes) of every chunk of an array holding `rows` from row 0, chunked by `chunk_rows`
    along the first axis only: the edge chunk padded with the fill value (0) to its full shape,
    as zarr stores it."""
    codec = compressor(codecs)
    tail = (0,) * (rows.ndim - 1)
    for k, start in enumerate(range(0, len(rows), chunk_rows)):
        block = rows[start : start + chunk_rows]
        if len(block) < chunk_rows:
            block = np.concatenate([block, np.zeros((chunk_rows - len(block), *rows.shape[1:]), rows.dtype)])
        data = np.ascontiguousarray(block.astype(block.dtype.newbyteorder("<"), copy=False))
        yield chunk_key((k, *tail), separator), bytes(codec.encode(data.view(np.uint8).reshape(-1)))
