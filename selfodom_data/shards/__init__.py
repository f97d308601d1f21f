"""THE CONTRACT between the data and model wings: shard format v2 (see ``docs/shard_format.md``).

Layout::

    SHARDS/index.json                          every complete sequence
    SHARDS/<dataset>/<sequence>.zarr/          one zarr v3 group per sequence
    SHARDS/<dataset>/<sequence>.zarr/labels/   optional pseudo labels (eps, eps_valid, pseudo_depth)

Atomicity: a sequence is written under ``SHARDS/<dataset>/.<sequence>.zarr.partial-<pid>`` and renamed to
its final name only when every array is written, so a store under its final name is always complete.
Labels are written to a hidden sibling group and swapped in by directory renames, so a crash leaves the
old labels or none, never half. ``index.json`` is rebuilt from the complete stores and replaced
atomically.

Modules: :mod:`.schema` (names, dtypes, encoding), :mod:`.writer`, :mod:`.reader`, :mod:`.index`,
:mod:`.labels` (the labels group), :mod:`.windows`, :mod:`.files` (atomic writes), :mod:`.leakage` (the
split-leakage guard), :mod:`.frame_files` (per-frame arrays written and read straight from zarr's shard
files). This package imports only numpy, zarr and zarr's own codec libraries (numcodecs, google-crc32c),
so the trainer can use it.
"""

from .files import atomic_write_text
from .index import (
    IndexEntry,
    match_sequences,
    open_stores,
    read_index,
    rebuild_index,
    select_stores,
    sequence_name_matches,
)
from .labels import clean_label_partials, create_label_arrays, label_writer
from .leakage import LeakageError, LeakageWarning, Overlap, RawUse, check_split_leakage, find_overlaps
from .reader import ShardStore, lidar_return_counts, lidar_returns
from .schema import (
    ARRAYS,
    FORMAT,
    FORMAT_VERSION,
    FRAMES_PER_SHARD,
    INDEX_NAME,
    LABEL_ARRAYS,
    LABELS_GROUP,
    REQUIRED_ATTRS,
    ShardError,
    enable_zarrs,
    store_path,
    toolkit_version,
)
from .windows import compute_window_starts, compute_window_starts_by_time
from .writer import ShardWriter, remove_partials

__all__ = [
    "ARRAYS",
    "FORMAT",
    "FORMAT_VERSION",
    "FRAMES_PER_SHARD",
    "INDEX_NAME",
    "LABELS_GROUP",
    "LABEL_ARRAYS",
    "REQUIRED_ATTRS",
    "IndexEntry",
    "LeakageError",
    "LeakageWarning",
    "Overlap",
    "RawUse",
    "ShardError",
    "ShardStore",
    "ShardWriter",
    "atomic_write_text",
    "check_split_leakage",
    "clean_label_partials",
    "compute_window_starts",
    "compute_window_starts_by_time",
    "create_label_arrays",
    "enable_zarrs",
    "find_overlaps",
    "label_writer",
    "lidar_return_counts",
    "lidar_returns",
    "match_sequences",
    "open_stores",
    "read_index",
    "rebuild_index",
    "remove_partials",
    "select_stores",
    "sequence_name_matches",
    "store_path",
    "toolkit_version",
]
