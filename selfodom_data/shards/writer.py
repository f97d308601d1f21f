"""The atomic writer of one sequence store.

A sequence is written under ``SHARDS/<dataset>/.<sequence>.zarr.partial-<pid>`` and renamed to its final
name only when every array is written, so a store under its final name is always complete; then
``index.json`` is rebuilt from the complete stores and replaced atomically.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from .files import disk_errors, swap_in_dir
from .frame_files import FrameStreamWriter, frame_layout
from .index import rebuild_index
from .schema import (
    ARRAYS,
    FORMAT,
    FORMAT_VERSION,
    PARTIAL,
    PER_FRAME_IMAGES,
    REQUIRED_ATTRS,
    STATS_ARRAYS,
    ShardError,
    create_array,
    jsonable,
    store_path,
    toolkit_version,
)


class ShardWriter:
    """Writes one sequence store under a temporary name; ``commit()`` renames it into place.

    Usage::

        with ShardWriter(root, "kitti", "09", n_frames=N, height=H, width=W, channels=3,
                         imu_samples=11, attrs={...}) as w:
            w.write_frames(0, image=imgs, lidar_depth=depths)   # per-frame arrays, any block
            w.write("pose", poses)                              # whole arrays
            w.commit()

    Leaving the ``with`` block without ``commit()`` (an exception) deletes the partial store; a killed
    process leaves only a hidden ``.partial-`` directory that readers ignore and the next build removes.
    """

    def __init__(
        self,
        root: str | Path,
        dataset: str,
        sequence: str,
        *,
        n_frames: int,
        height: int,
        width: int,
        channels: int,
        imu_samples: int,
        attrs: Mapping[str, Any],
        overwrite: bool = False,
    ):
        self.root = Path(root)
        self.final = store_path(root, dataset, sequence)
        if self.final.exists() and not overwrite:
            raise FileExistsError(f"{self.final}: store exists (use overwrite)")
        if channels not in (1, 3):
            raise ValueError(f"channels must be 1 or 3, got {channels}")
        self.final.parent.mkdir(parents=True, exist_ok=True)
        remove_partials(self.final.parent, sequence)
        self.tmp = self.final.parent / f".{sequence}.zarr{PARTIAL}{os.getpid()}"
        self.n = int(n_frames)
        self.dims = {
            "N": self.n,
            "I": max(self.n - 1, 0),
            "H": int(height),
            "W_": int(width),
            "C": int(channels),
            "m": int(imu_samples),
            "3": 3,
            "4": 4,
            "6": 6,
        }
        with disk_errors(self.final, "the store's metadata", NOT_COMMITTED):
            self.group = zarr.open_group(self.tmp, mode="w", zarr_format=3)
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "dataset": dataset,
            "sequence": sequence,
            "height": int(height),
            "width": int(width),
            "imu_samples_per_interval": int(imu_samples),
            "toolkit_version": toolkit_version(),
        }
        meta.update(dict(attrs))
        missing = [k for k in REQUIRED_ATTRS if k not in meta]
        if missing:
            raise ValueError(f"{self.final}: missing shard attributes {missing}")
        with disk_errors(self.final, "the store's metadata", NOT_COMMITTED):
            self.group.attrs.update(jsonable(meta))
        self._arrays: dict[str, zarr.Array] = {}
        self._streams: dict[str, FrameStreamWriter | None] = {}
        self._lidar_returns = np.zeros(self.n, dtype=np.int32)
        self._written: set[str] = set()
        self.committed = False

    def _shape(self, name: str, template: tuple[str, ...]) -> tuple[int, ...]:
        if name == "window_start":
            raise KeyError("window_start is written whole with write()")
        return tuple(self.dims[t] for t in template)

    def _array(self, name: str) -> zarr.Array:
        if name not in self._arrays:
            dtype, tmpl = ARRAYS[name]
            self._arrays[name] = create_array(self.group, name, self._shape(name, tmpl), dtype)
        return self._arrays[name]

    def _stream(self, name: str) -> FrameStreamWriter | None:
        if name not in self._streams:
            arr = self._array(name)
            lay = frame_layout(arr, self.tmp / name) if name in PER_FRAME_IMAGES else None
            self._streams[name] = FrameStreamWriter(lay) if lay is not None else None
        return self._streams[name]

    def _disk(self, what: str) -> contextlib.AbstractContextManager[None]:
        """OSError (full disk, EFBIG, ...) -> one-line ShardError naming the store (:data:`NOT_COMMITTED`)."""
        return disk_errors(self.final, what, NOT_COMMITTED)

    def write_frames(self, start: int, **arrays: np.ndarray) -> None:
        """Write per-frame arrays (``image``, ``lidar_depth``) for frames ``start:start+len``, any block
        size, any order (call it from one thread at a time: the arrays are created on first use).

        Frames are compressed on arrival and a shard file is written when its last frame is in
        (:class:`~.frame_files.FrameStreamWriter`, the same bytes as zarr's writer), so a builder that hands
        over each frame as it is made never waits for a block to compress at the end.
        """
        with self._disk(", ".join(arrays)):
            self._write_frames(start, **arrays)

    def _write_frames(self, start: int, **arrays: np.ndarray) -> None:
        for name, value in arrays.items():
            arr = self._array(name)
            value = np.asarray(value, dtype=arr.dtype)
            if value.shape[1:] != arr.shape[1:]:
                raise ValueError(f"{name}: block shape {value.shape} does not fit array {arr.shape}")
            if start < 0 or start + len(value) > arr.shape[0]:
                raise ValueError(
                    f"{name}: frames {start}..{start + len(value) - 1} outside 0..{arr.shape[0] - 1}"
                )
            if name == "lidar_depth":
                self._lidar_returns[start : start + len(value)] = np.count_nonzero(
                    value.reshape(len(value), -1) > 0, axis=1
                )
            stream = self._stream(name)
            if stream is None:
                arr[start : start + len(value)] = value
            else:
                for j, frame in enumerate(value):
                    stream.put(start + j, frame)
            self._written.add(name)

    @property
    def lidar_returns(self) -> np.ndarray:
        """(N,) pixels with a LIDAR return per frame written so far (``lidar_returns`` at commit)."""
        return self._lidar_returns

    def write(self, name: str, value: np.ndarray) -> None:
        """Write a whole array (small arrays, and ``window_start`` of any length)."""
        with self._disk(name):
            self._write(name, value)

    def _write(self, name: str, value: np.ndarray) -> None:
        dtype, tmpl = ARRAYS[name]
        value = np.asarray(value, dtype=dtype)
        if name == "window_start":
            if value.size:
                create_array(self.group, name, value.shape, dtype)[...] = value
            else:
                self.group.create_array(name=name, shape=(0,), dtype=dtype, chunks=(1,), fill_value=0)
        else:
            expect = self._shape(name, tmpl)
            if value.shape != expect:
                raise ValueError(f"{name}: shape {value.shape}, expected {expect}")
            if name in PER_FRAME_IMAGES:
                self.write_frames(0, **{name: value})
                return
            self._array(name)[...] = value
        self._written.add(name)

    def write_arrays(self, **arrays: np.ndarray) -> None:
        """:meth:`write` for several whole arrays at once (``timestamp=..., pose=..., ...``)."""
        for name, value in arrays.items():
            self.write(name, value)

    def set_attrs(self, **attrs: Any) -> None:
        self.group.attrs.update(jsonable(attrs))

    def commit(self) -> Path:
        """Check completeness, rename the store into place and update ``index.json``."""
        missing = [k for k in ARRAYS if k not in self._written]
        if missing:
            raise ShardError(f"{self.final}: arrays not written: {missing}")
        with self._disk("the last shard files"):
            for stream in self._streams.values():
                if stream is not None:
                    stream.close()
            dtype, _ = STATS_ARRAYS["lidar_returns"]
            create_array(self.group, "lidar_returns", (self.n,), dtype)[...] = self._lidar_returns
            swap_in_dir(self.tmp, self.final)
        self.committed = True
        rebuild_index(self.root)
        return self.final

    def abort(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        if not self.committed:
            self.abort()


#: what a failed store write leaves: said in its one-line error
NOT_COMMITTED = "the store was not committed and its partial folder is removed; free space and rerun"


def remove_partials(folder: Path, sequence: str | None = None) -> None:
    """Delete leftovers of interrupted writes (``.partial-``/``.old-`` directories) in ``folder``."""
    if not folder.exists():
        return
    for p in folder.iterdir():
        if p.name.startswith(".") and (PARTIAL in p.name or ".old-" in p.name):
            if sequence is None or p.name.startswith(f".{sequence}.zarr"):
                shutil.rmtree(p, ignore_errors=True)
