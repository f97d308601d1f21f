"""Shard format v3: names, dtypes, shapes, attributes and on-disk encoding (see ``docs/shard_format.md``).

Layout::

    SHARDS/index.json                          every complete sequence
    SHARDS/<dataset>/<sequence>.zarr/          one zarr v3 group per sequence
    SHARDS/<dataset>/<sequence>.zarr/labels/   optional pseudo labels (eps, eps_valid, pseudo_depth)
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BloscCodec, Crc32cCodec, ZstdCodec

FORMAT = "selfodom-shard"
FORMAT_VERSION = 3
# v1 (toolkit 0.1): every array zstd level 3. v2: the per-array codecs of :func:`compressor` (the layout,
# names, dtypes and attributes are unchanged, and zarr reads either from the metadata). v3: v2 + a crc32c
# of every compressed chunk (zarr v3's ``crc32c`` codec after the compressor), checked on every read.
READ_VERSIONS = (1, 2, 3)
CHECKSUM_VERSIONS = (3,)  # formats whose every chunk carries a crc32c
INDEX_NAME = "index.json"
FRAMES_PER_SHARD = 64
LABELS_GROUP = "labels"
PARTIAL = ".partial-"

# name -> (dtype, shape template). "N" frames, "I" = N-1 intervals, "W" windows, "m" IMU samples per
# interval, "H","W_" image size, "C" channels. Order = write order in docs/shard_format.md.
ARRAYS: dict[str, tuple[str, tuple[str, ...]]] = {
    "image": ("uint8", ("N", "H", "W_", "C")),
    "timestamp": ("float64", ("N",)),
    "frame_index": ("int64", ("N",)),
    "intrinsics": ("float64", ("3", "3")),
    "lidar_depth": ("float32", ("N", "H", "W_")),
    "pose": ("float64", ("N", "4", "4")),
    "imu": ("float32", ("I", "m", "6")),
    "imu_timestamp": ("float64", ("I", "m")),
    "imu_valid": ("bool", ("I",)),
    "T_cam_imu": ("float64", ("4", "4")),
    "window_start": ("int64", ("W",)),
}
LABEL_ARRAYS: dict[str, tuple[str, tuple[str, ...]]] = {
    "eps": ("float32", ("N",)),
    "eps_valid": ("bool", ("N",)),
    "pseudo_depth": ("float32", ("N", "H", "W_")),
}
# Written by the writer from the frames it is given (format 2; absent in v1 stores): statistics that let
# ``inspect`` summarise a long drive without reading every frame.
STATS_ARRAYS: dict[str, tuple[str, tuple[str, ...]]] = {
    "lidar_returns": ("int32", ("N",)),  # pixels with a LIDAR return (lidar_depth > 0) per frame
}
REQUIRED_ATTRS = (
    "format",
    "format_version",
    "dataset",
    "sequence",
    "source",
    "split",
    "camera",
    "height",
    "width",
    "imu_source",
    "timestamp_source",
    "pose_source",
    "window_length",
    "window_stride",
    "imu_samples_per_interval",
    "toolkit_version",
)
PER_FRAME_IMAGES = ("image", "lidar_depth", "pseudo_depth")

# Writers always use zarr's default codec pipeline: the optional zarrs pipeline writes the same data with
# run-to-run differences in shard byte layout, and the format promises identical bytes for identical input.
# (The pipeline is bound to an array object when it is created, so readers may still use zarrs.)
WRITE_PIPELINE = "zarr.core.codec_pipeline.BatchedCodecPipeline"


class ShardError(RuntimeError):
    """A shard store or index is missing, incomplete or not of the expected format."""


class CorruptChunkError(ShardError):
    """A chunk (or a shard file's index) fails its checksum or does not decode; the one-line message names
    the store, the array and the frame(s)."""


def toolkit_version() -> str:
    """The installed selfodom version (recorded in every store)."""
    from selfodom_data import __version__

    return __version__


def enable_zarrs() -> bool:
    """Use the Rust ``zarrs`` codec pipeline for reads when it is importable (about 2x faster)."""
    try:
        import zarrs  # noqa: F401
    except ImportError:
        return False
    zarr.config.set({"codec_pipeline.path": "zarrs.ZarrsCodecPipeline"})
    return True


def store_path(root: str | Path, dataset: str, sequence: str) -> Path:
    """``SHARDS/<dataset>/<sequence>.zarr``."""
    return Path(root) / dataset / f"{sequence}.zarr"


def chunking(name: str, shape: tuple[int, ...]) -> dict[str, Any]:
    """One frame per chunk, 64 frames per shard file for per-frame images; one chunk for small arrays."""
    if name in PER_FRAME_IMAGES and shape[0] > 0:
        per = min(FRAMES_PER_SHARD, shape[0])
        return {"chunks": (1, *shape[1:]), "shards": (per, *shape[1:])}
    if len(shape) >= 1 and shape[0] > 4096:
        return {"chunks": (4096, *shape[1:])}
    return {"chunks": tuple(max(1, s) for s in shape)}


# The codec of each array kind, chosen by measurement (benchmarks/shard_codecs.py, docs/shard_format.md):
# one blosc block per frame (the whole chunk), zstd level 1; bit-shuffled uint8 images (-13 % bytes, 2.8x
# faster to write than zstd 3), byte-shuffled float32 pseudo depth (-27 %, 2.2x); sparse LIDAR depth
# stays zstd 3 (mostly zeros: shuffling makes it larger).
CODECS: dict[str, dict[str, Any]] = {
    "image": {"cname": "zstd", "clevel": 1, "shuffle": "bitshuffle"},
    "pseudo_depth": {"cname": "zstd", "clevel": 1, "shuffle": "shuffle"},
}


def compressor(name: str, shape: tuple[int, ...], dtype: str) -> BloscCodec | ZstdCodec:
    """The format's compressor of array ``name`` (one frame per chunk for per-frame arrays)."""
    if name in CODECS and len(shape) >= 2:
        item = np.dtype(dtype).itemsize
        frame = int(np.prod(shape[1:])) * item
        return BloscCodec(typesize=item, blocksize=frame, **CODECS[name])
    return ZstdCodec(level=3)


def compressors(name: str, shape: tuple[int, ...], dtype: str) -> tuple[Any, ...]:
    """The bytes-to-bytes codecs of array ``name``: its :func:`compressor`, then a crc32c of the compressed
    chunk (format 3; chosen over zstd's frame checksum by measurement, docs/shard_format.md)."""
    return (compressor(name, shape, dtype), Crc32cCodec())


def create_array(group: zarr.Group, name: str, shape: tuple[int, ...], dtype: str) -> zarr.Array:
    """Create array ``name`` with the format's codecs and chunking (written by the default pipeline)."""
    with zarr.config.set({"codec_pipeline.path": WRITE_PIPELINE}):
        return group.create_array(
            name=name,
            shape=shape,
            dtype=dtype,
            compressors=compressors(name, shape, dtype),
            fill_value=0,
            **chunking(name, shape),
        )


def jsonable(d: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``d`` with numpy values, paths and tuples turned into JSON types (for zarr attrs)."""

    def conv(v: Any) -> Any:
        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, Mapping):
            return {str(k): conv(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [conv(x) for x in v]
        return v

    return {str(k): conv(v) for k, v in d.items()}
