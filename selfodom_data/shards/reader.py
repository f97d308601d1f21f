"""Read access to one complete sequence store (numpy + zarr only, so the trainer can use it)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import zarr

from .frame_files import FrameReader, frame_layout
from .schema import FORMAT, FORMAT_VERSION, FRAMES_PER_SHARD, LABELS_GROUP, READ_VERSIONS, ShardError


class ShardStore:
    """Read access to one complete sequence store. Arrays are opened lazily and read on demand.

    Safe to create in a parent process and use after ``fork`` (zarr resets its event loop), but
    DataLoader workers should construct their own (pickling keeps only the path).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if self.path.name.startswith(".") or not (self.path / "zarr.json").exists():
            near = sorted(self.path.parent.glob(f"*_{self.path.name}")) if self.path.suffix == ".zarr" else []
            hint = f" (did you mean {near[0]}?)" if len(near) == 1 else ""
            raise ShardError(f"{self.path}: not a complete shard store{hint}")
        try:
            self.group = zarr.open_group(self.path, mode="r", zarr_format=3)
        except Exception as e:  # noqa: BLE001
            raise ShardError(f"{self.path}: cannot open zarr group ({e})") from e
        self.attrs: dict[str, Any] = dict(self.group.attrs)
        if self.attrs.get("format") != FORMAT:
            raise ShardError(f"{self.path}: attribute format={self.attrs.get('format')!r}, not {FORMAT!r}")
        if int(self.attrs.get("format_version", -1)) not in READ_VERSIONS:
            raise ShardError(
                f"{self.path}: format_version {self.attrs.get('format_version')} not supported (this "
                f"toolkit reads {', '.join(map(str, READ_VERSIONS))}; it writes {FORMAT_VERSION})"
            )
        self._cache: dict[str, zarr.Array] = {}
        self._readers: dict[str, FrameReader | None] = {}

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path}

    def __setstate__(self, state: dict[str, Any]) -> None:
        ShardStore.__init__(self, state["path"])

    def __repr__(self) -> str:
        return f"ShardStore({str(self.path)!r})"

    @property
    def dataset(self) -> str:
        return self.attrs["dataset"]

    @property
    def sequence(self) -> str:
        return self.attrs["sequence"]

    @property
    def split(self) -> str:
        return self.attrs["split"]

    @property
    def n_frames(self) -> int:
        return int(self.array("timestamp").shape[0])

    def array_names(self) -> list[str]:
        return sorted(k for k, _ in self.group.arrays())

    def array(self, name: str) -> zarr.Array:
        if name not in self._cache:
            try:
                self._cache[name] = self.group[name]
            except KeyError as e:
                raise ShardError(f"{self.path}: no array {name!r}") from e
        return self._cache[name]

    def frames(self, name: str, start: int, stop: int) -> np.ndarray:
        """Frames ``[start, stop)`` of a per-frame array (``image``, ``lidar_depth``,
        ``labels/pseudo_depth``): read straight from the shard files (:mod:`.frame_files`) when the array
        has the format's layout, else through zarr; the values are the same."""
        if name not in self._readers:
            arr = self.array(name)
            lay = frame_layout(arr, self.path / name)
            self._readers[name] = FrameReader(lay) if lay is not None else None
        reader = self._readers[name]
        if reader is None:
            return np.asarray(self.array(name)[start:stop])
        return reader.read(start, stop)

    def __getitem__(self, name: str) -> np.ndarray:
        """The whole array ``name`` as numpy (``labels/eps`` style paths reach the labels group)."""
        return self.array(name)[...]

    @property
    def intrinsics(self) -> np.ndarray:
        return self["intrinsics"]

    @property
    def window_start(self) -> np.ndarray:
        return self["window_start"]

    # labels ------------------------------------------------------------------------------------------
    @property
    def has_labels(self) -> bool:
        return (self.path / LABELS_GROUP / "zarr.json").exists()

    @property
    def label_attrs(self) -> dict[str, Any]:
        if not self.has_labels:
            raise ShardError(
                f"{self.path}: no pseudo labels (run `selfodom-data label SHARDS --depth-model depth.ts`)"
            )
        return dict(zarr.open_group(self.path / LABELS_GROUP, mode="r", zarr_format=3).attrs)

    def label(self, name: str) -> zarr.Array:
        """A label array (``eps``, ``eps_valid``, ``pseudo_depth``)."""
        if not self.has_labels:
            raise ShardError(
                f"{self.path}: no pseudo labels (run `selfodom-data label SHARDS --depth-model depth.ts`)"
            )
        return self.array(f"{LABELS_GROUP}/{name}")

    # windows -----------------------------------------------------------------------------------------
    def window(self, start: int, n: int | None = None, *, with_labels: bool = False) -> dict[str, np.ndarray]:
        """Frames ``start .. start+n-1`` and their n-1 IMU intervals as numpy arrays."""
        n = int(n or self.attrs["window_length"])
        sl, isl = slice(start, start + n), slice(start, start + n - 1)
        out = {
            "image": self.frames("image", start, start + n),
            "timestamp": self.array("timestamp")[sl],
            "lidar_depth": self.frames("lidar_depth", start, start + n),
            "pose": self.array("pose")[sl],
            "imu": self.array("imu")[isl],
            "imu_timestamp": self.array("imu_timestamp")[isl],
            "imu_valid": self.array("imu_valid")[isl],
        }
        if with_labels:
            self.label("pseudo_depth")  # the "no labels" error
            out["pseudo_depth"] = self.frames(f"{LABELS_GROUP}/pseudo_depth", start, start + n)
            out["eps"] = self.label("eps")[sl]
        return out


def lidar_return_counts(store: ShardStore, max_frames: int = 256) -> tuple[np.ndarray, np.ndarray, str]:
    """Pixels with a LIDAR return per frame for a summary, without reading every frame of a long drive:
    (counts, the frames they belong to, where they come from). ``stored``: the writer's ``lidar_returns``
    array (format 2, every frame); else ``all`` frames when there are at most ``max_frames``, else
    ``sampled``: ``max_frames`` frames evenly spread over the drive."""
    n = store.n_frames
    if "lidar_returns" in store.array_names():
        return np.asarray(store["lidar_returns"], dtype=np.int64), np.arange(n), "stored"
    if n <= max_frames:
        return lidar_returns(store), np.arange(n), "all"
    idx = np.unique(np.linspace(0, n - 1, max_frames).round().astype(np.int64))
    counts = np.array([int(np.count_nonzero(store.frames("lidar_depth", k, k + 1) > 0)) for k in idx])
    return counts, idx, "sampled"


def lidar_returns(store: ShardStore, min_m: float | None = None, max_m: float | None = None) -> np.ndarray:
    """(N,) int64 pixels per frame with a LIDAR return (``lidar_depth > 0``), optionally only those within
    ``[min_m, max_m]`` metres (inclusive); read in 64-frame blocks."""
    arr = store.array("lidar_depth")
    n = int(arr.shape[0])
    out = np.zeros(n, dtype=np.int64)
    for s in range(0, n, FRAMES_PER_SHARD):
        blk = np.asarray(arr[s : s + FRAMES_PER_SHARD])
        ok = blk > 0
        if min_m is not None:
            ok &= blk >= min_m
        if max_m is not None:
            ok &= blk <= max_m
        out[s : s + len(blk)] = ok.reshape(len(blk), -1).sum(axis=1)
    return out
