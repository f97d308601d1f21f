"""The ``labels`` group of a store (``eps``, ``eps_valid``, ``pseudo_depth``): written aside, swapped in."""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import zarr

from .files import disk_errors, swap_in_dir
from .reader import ShardStore
from .schema import LABEL_ARRAYS, LABELS_GROUP, PARTIAL, ShardError, create_array, jsonable


@contextlib.contextmanager
def label_writer(store: ShardStore | str | Path, attrs: Mapping[str, Any]) -> Iterator[zarr.Group]:
    """Write a new ``labels`` group aside and swap it in atomically on success.

    Yields an open zarr group to fill with ``eps``, ``eps_valid``, ``pseudo_depth`` (use
    :func:`create_label_arrays`). On an exception the new group is removed and old labels stay.
    """
    path = store.path if isinstance(store, ShardStore) else Path(store)
    tmp = path / f".{LABELS_GROUP}{PARTIAL}{os.getpid()}"
    kept = "the store and its previous labels (if any) are intact; free space and relabel"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        with disk_errors(path / LABELS_GROUP, "the labels", kept):
            g = zarr.open_group(tmp, mode="w", zarr_format=3)
            g.attrs.update(jsonable(attrs))
            yield g
            missing = [k for k in LABEL_ARRAYS if k not in {n for n, _ in g.arrays()}]
            if missing:
                raise ShardError(f"{path}: label arrays not written: {missing}")
            swap_in_dir(tmp, path / LABELS_GROUP)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def create_label_arrays(group: zarr.Group, n_frames: int, height: int, width: int) -> dict[str, zarr.Array]:
    """Create the label arrays (``eps`` (N,) f4, ``eps_valid`` (N,) bool, ``pseudo_depth`` (N,H,W) f4)."""
    dims = {"N": n_frames, "H": height, "W_": width}
    return {
        name: create_array(group, name, tuple(dims[t] for t in tmpl), dtype)
        for name, (dtype, tmpl) in LABEL_ARRAYS.items()
    }


def clean_label_partials(path: str | Path) -> None:
    """Remove hidden label groups left by an interrupted label run."""
    for p in Path(path).iterdir():
        if p.name.startswith(f".{LABELS_GROUP}"):
            shutil.rmtree(p, ignore_errors=True)
