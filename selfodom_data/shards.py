"""THE CONTRACT between the data and model wings: shard format v1 (see ``docs/shard_format.md``).

Layout::

    SHARDS/index.json                          every complete sequence
    SHARDS/<dataset>/<sequence>.zarr/          one zarr v3 group per sequence
    SHARDS/<dataset>/<sequence>.zarr/labels/   optional pseudo labels (eps, eps_valid, pseudo_depth)

Atomicity: a sequence is written under ``SHARDS/<dataset>/.<sequence>.zarr.partial-<pid>`` and renamed to
its final name only when every array is written, so a store under its final name is always complete.
Labels are written to a hidden sibling group and swapped in by directory renames, so a crash leaves the
old labels or none, never half. ``index.json`` is rebuilt from the complete stores and replaced
atomically.

This module imports only numpy and zarr, so the trainer can use it.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import ZstdCodec

FORMAT = "selfodom-shard"
FORMAT_VERSION = 1
INDEX_NAME = "index.json"
FRAMES_PER_SHARD = 64
LABELS_GROUP = "labels"
_PARTIAL = ".partial-"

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
REQUIRED_ATTRS = (
    "format", "format_version", "dataset", "sequence", "source", "split", "camera", "height", "width",
    "imu_source", "timestamp_source", "pose_source", "window_length", "window_stride",
    "imu_samples_per_interval", "toolkit_version",
)


class ShardError(RuntimeError):
    """A shard store or index is missing, incomplete or not of the expected format."""


def toolkit_version() -> str:
    try:
        from importlib.metadata import version

        return version("selfodom")
    except Exception:  # pragma: no cover - running from a source tree without install
        return "0+unknown"


def enable_zarrs() -> bool:
    """Use the Rust ``zarrs`` codec pipeline when it is importable (about 2x faster reads)."""
    try:
        import zarrs  # noqa: F401
    except ImportError:
        return False
    zarr.config.set({"codec_pipeline.path": "zarrs.ZarrsCodecPipeline"})
    return True


def compute_window_starts(frame_index: np.ndarray, n: int, stride: int = 1) -> np.ndarray:
    """First stored frame of every window of ``n`` consecutive frames with no gap in ``frame_index``.

    ``frame_index`` holds the source frame number of each stored frame; a jump larger than one is a gap
    that no window may span. Starts are taken every ``stride`` frames within each gap-free run.
    """
    fi = np.asarray(frame_index, dtype=np.int64)
    if n < 1 or stride < 1:
        raise ValueError(f"window length {n} and stride {stride} must be >= 1")
    if len(fi) < n:
        return np.zeros(0, dtype=np.int64)
    breaks = np.concatenate([[0], np.nonzero(np.diff(fi) != 1)[0] + 1, [len(fi)]])
    starts: list[np.ndarray] = []
    for a, b in zip(breaks[:-1], breaks[1:], strict=True):
        if b - a >= n:
            starts.append(np.arange(a, b - n + 1, stride, dtype=np.int64))
    return np.concatenate(starts) if starts else np.zeros(0, dtype=np.int64)


def store_path(root: str | Path, dataset: str, sequence: str) -> Path:
    return Path(root) / dataset / f"{sequence}.zarr"


def _chunking(name: str, shape: tuple[int, ...]) -> dict[str, Any]:
    """One frame per chunk, 64 frames per shard file for per-frame arrays; one chunk for small ones."""
    if name in ("image", "lidar_depth", "pseudo_depth") and shape[0] > 0:
        per = min(FRAMES_PER_SHARD, shape[0])
        return {"chunks": (1, *shape[1:]), "shards": (per, *shape[1:])}
    if len(shape) >= 1 and shape[0] > 4096:
        return {"chunks": (4096, *shape[1:])}
    return {"chunks": tuple(max(1, s) for s in shape)}


# Writers always use zarr's default codec pipeline: the optional zarrs pipeline writes the same data with
# run-to-run differences in shard byte layout, and the format promises identical bytes for identical input.
# (The pipeline is bound to an array object when it is created, so readers may still use zarrs.)
WRITE_PIPELINE = "zarr.core.codec_pipeline.BatchedCodecPipeline"


def _create(group: zarr.Group, name: str, shape: tuple[int, ...], dtype: str) -> zarr.Array:
    with zarr.config.set({"codec_pipeline.path": WRITE_PIPELINE}):
        return group.create_array(
            name=name, shape=shape, dtype=dtype, compressors=ZstdCodec(level=3), fill_value=0,
            **_chunking(name, shape),
        )


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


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

    def __init__(self, root: str | Path, dataset: str, sequence: str, *, n_frames: int, height: int,
                 width: int, channels: int, imu_samples: int, attrs: Mapping[str, Any],
                 overwrite: bool = False):
        self.root = Path(root)
        self.final = store_path(root, dataset, sequence)
        if self.final.exists() and not overwrite:
            raise FileExistsError(f"{self.final}: store exists (use overwrite)")
        if channels not in (1, 3):
            raise ValueError(f"channels must be 1 or 3, got {channels}")
        self.final.parent.mkdir(parents=True, exist_ok=True)
        remove_partials(self.final.parent, sequence)
        self.tmp = self.final.parent / f".{sequence}.zarr{_PARTIAL}{os.getpid()}"
        self.n = int(n_frames)
        self.dims = {"N": self.n, "I": max(self.n - 1, 0), "H": int(height), "W_": int(width),
                     "C": int(channels), "m": int(imu_samples), "3": 3, "4": 4, "6": 6}
        self.group = zarr.open_group(self.tmp, mode="w", zarr_format=3)
        meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "dataset": dataset,
                "sequence": sequence, "height": int(height), "width": int(width),
                "imu_samples_per_interval": int(imu_samples), "toolkit_version": toolkit_version()}
        meta.update(dict(attrs))
        missing = [k for k in REQUIRED_ATTRS if k not in meta]
        if missing:
            raise ValueError(f"{self.final}: missing shard attributes {missing}")
        self.group.attrs.update(_jsonable(meta))
        self._arrays: dict[str, zarr.Array] = {}
        self._written: set[str] = set()
        self.committed = False

    def _shape(self, name: str, template: tuple[str, ...]) -> tuple[int, ...]:
        if name == "window_start":
            raise KeyError("window_start is written whole with write()")
        return tuple(self.dims[t] for t in template)

    def _array(self, name: str) -> zarr.Array:
        if name not in self._arrays:
            dtype, tmpl = ARRAYS[name]
            self._arrays[name] = _create(self.group, name, self._shape(name, tmpl), dtype)
        return self._arrays[name]

    def write_frames(self, start: int, **arrays: np.ndarray) -> None:
        """Write per-frame arrays (``image``, ``lidar_depth``, ...) for frames ``start:start+len``.

        Writing in blocks aligned to 64 frames avoids read-modify-write of shard files.
        """
        for name, value in arrays.items():
            arr = self._array(name)
            value = np.asarray(value, dtype=arr.dtype)
            if value.shape[1:] != arr.shape[1:]:
                raise ValueError(f"{name}: block shape {value.shape} does not fit array {arr.shape}")
            arr[start:start + len(value)] = value
            self._written.add(name)

    def write(self, name: str, value: np.ndarray) -> None:
        """Write a whole array (small arrays, and ``window_start`` of any length)."""
        dtype, tmpl = ARRAYS[name]
        value = np.asarray(value, dtype=dtype)
        if name == "window_start":
            arr = _create(self.group, name, value.shape, dtype) if value.size else self.group.create_array(
                name=name, shape=(0,), dtype=dtype, chunks=(1,), fill_value=0)
            if value.size:
                arr[...] = value
        else:
            expect = self._shape(name, tmpl)
            if value.shape != expect:
                raise ValueError(f"{name}: shape {value.shape}, expected {expect}")
            self._array(name)[...] = value
        self._written.add(name)

    def set_attrs(self, **attrs: Any) -> None:
        self.group.attrs.update(_jsonable(attrs))

    def commit(self) -> Path:
        """Check completeness, rename the store into place and update ``index.json``."""
        missing = [k for k in ARRAYS if k not in self._written]
        if missing:
            raise ShardError(f"{self.final}: arrays not written: {missing}")
        _fsync_dir(self.tmp)
        if self.final.exists():
            trash = self.final.parent / f".{self.final.name}.old-{os.getpid()}"
            os.rename(self.final, trash)
            os.rename(self.tmp, self.final)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.rename(self.tmp, self.final)
        _fsync_dir(self.final.parent)
        self.committed = True
        rebuild_index(self.root)
        return self.final

    def abort(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if not self.committed:
            self.abort()


def remove_partials(folder: Path, sequence: str | None = None) -> None:
    """Delete leftovers of interrupted writes (``.partial-``/``.old-`` directories) in ``folder``."""
    if not folder.exists():
        return
    for p in folder.iterdir():
        if p.name.startswith(".") and (_PARTIAL in p.name or ".old-" in p.name):
            if sequence is None or p.name.startswith(f".{sequence}.zarr"):
                shutil.rmtree(p, ignore_errors=True)


def _jsonable(d: Mapping[str, Any]) -> dict[str, Any]:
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


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics (3,3) or projection (3,4) for an image resized by ``sx`` (x) and ``sy`` (y).

    Pixel-centre convention (0-based centres, as ``cv2.resize``): ``K' = S · K`` with
    ``S = [[sx, 0, (sx-1)/2], [0, sy, (sy-1)/2], [0, 0, 1]]``, i.e. ``fx' = sx·fx``,
    ``cx' = (cx + 0.5)·sx - 0.5``. This is the rule behind the stored ``intrinsics`` of every builder and
    the trainer's on-the-fly resize. Convert a KITTI ``P_rect``/``K`` with
    ``selfodom_data.projection.one_based_to_centre`` first.
    """
    M = np.asarray(K, dtype=np.float64)
    S = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    return S @ M


# ----------------------------------------------------------------------------------------------- index
@dataclass(frozen=True)
class IndexEntry:
    dataset: str
    sequence: str
    split: str
    source: str
    frames: int
    windows: int
    format_version: int
    path: str  # relative to the SHARDS root


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def rebuild_index(root: str | Path) -> list[IndexEntry]:
    """Scan ``root`` for complete stores and atomically rewrite ``index.json``."""
    root = Path(root)
    entries: list[IndexEntry] = []
    for ds_dir in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        for sp in sorted(ds_dir.glob("*.zarr")):
            if sp.name.startswith("."):
                continue
            try:
                s = ShardStore(sp)
            except ShardError:
                continue
            a = s.attrs
            entries.append(IndexEntry(
                dataset=a["dataset"], sequence=a["sequence"], split=a["split"], source=a["source"],
                frames=s.n_frames, windows=int(s.array("window_start").shape[0]),
                format_version=int(a["format_version"]), path=str(sp.relative_to(root))))
    doc = {"format": f"{FORMAT}-index", "format_version": FORMAT_VERSION,
           "sequences": [asdict(e) for e in entries]}
    _atomic_write_text(root / INDEX_NAME, json.dumps(doc, indent=2) + "\n")
    return entries


def read_index(root: str | Path) -> list[IndexEntry]:
    """Entries of ``SHARDS/index.json``; raises ShardError naming the file when it is missing or bad."""
    p = Path(root) / INDEX_NAME
    if not p.exists():
        raise ShardError(f"{p}: no shard index (build shards with `selfodom-data build ...`)")
    try:
        doc = json.loads(p.read_text())
        return [IndexEntry(**e) for e in doc["sequences"]]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ShardError(f"{p}: not a selfodom shard index ({e})") from e


def open_stores(root: str | Path, split: str | None = None, dataset: str | None = None,
                sequences: list[str] | None = None) -> list[ShardStore]:
    """Open the indexed stores, optionally filtered by split, dataset and sequence ids."""
    root = Path(root)
    out = []
    for e in read_index(root):
        if split is not None and e.split != split:
            continue
        if dataset is not None and e.dataset != dataset:
            continue
        if sequences is not None and e.sequence not in sequences:
            continue
        out.append(ShardStore(root / e.path))
    return out


# ---------------------------------------------------------------------------------------------- reader
class ShardStore:
    """Read access to one complete sequence store. Arrays are opened lazily and read on demand.

    Safe to create in a parent process and use after ``fork`` (zarr resets its event loop), but
    DataLoader workers should construct their own (pickling keeps only the path).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if self.path.name.startswith(".") or not (self.path / "zarr.json").exists():
            raise ShardError(f"{self.path}: not a complete shard store")
        try:
            self.group = zarr.open_group(self.path, mode="r", zarr_format=3)
        except Exception as e:  # noqa: BLE001
            raise ShardError(f"{self.path}: cannot open zarr group ({e})") from e
        self.attrs: dict[str, Any] = dict(self.group.attrs)
        if self.attrs.get("format") != FORMAT:
            raise ShardError(f"{self.path}: attribute format={self.attrs.get('format')!r}, not {FORMAT!r}")
        if int(self.attrs.get("format_version", -1)) != FORMAT_VERSION:
            raise ShardError(f"{self.path}: format_version {self.attrs.get('format_version')} "
                             f"not supported (this toolkit reads {FORMAT_VERSION})")
        self._cache: dict[str, zarr.Array] = {}

    def __getstate__(self) -> dict[str, Any]:
        return {"path": self.path}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["path"])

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
            raise ShardError(f"{self.path}: no pseudo labels (run `selfodom-data label SHARDS "
                             f"--depth-model depth.ts`)")
        return dict(zarr.open_group(self.path / LABELS_GROUP, mode="r", zarr_format=3).attrs)

    def label(self, name: str) -> zarr.Array:
        """A label array (``eps``, ``eps_valid``, ``pseudo_depth``)."""
        if not self.has_labels:
            raise ShardError(f"{self.path}: no pseudo labels (run `selfodom-data label SHARDS "
                             f"--depth-model depth.ts`)")
        return self.array(f"{LABELS_GROUP}/{name}")

    # windows -----------------------------------------------------------------------------------------
    def window(self, start: int, n: int | None = None, *, with_labels: bool = False) -> dict[str, np.ndarray]:
        """Frames ``start .. start+n-1`` and their n-1 IMU intervals as numpy arrays."""
        n = int(n or self.attrs["window_length"])
        sl, isl = slice(start, start + n), slice(start, start + n - 1)
        out = {
            "image": self.array("image")[sl],
            "timestamp": self.array("timestamp")[sl],
            "lidar_depth": self.array("lidar_depth")[sl],
            "pose": self.array("pose")[sl],
            "imu": self.array("imu")[isl],
            "imu_timestamp": self.array("imu_timestamp")[isl],
            "imu_valid": self.array("imu_valid")[isl],
        }
        if with_labels:
            out["pseudo_depth"] = self.label("pseudo_depth")[sl]
            out["eps"] = self.label("eps")[sl]
        return out


# ---------------------------------------------------------------------------------------------- labels
@contextlib.contextmanager
def label_writer(store: ShardStore | str | Path, attrs: Mapping[str, Any]) -> Iterator[zarr.Group]:
    """Write a new ``labels`` group aside and swap it in atomically on success.

    Yields an open zarr group to fill with ``eps``, ``eps_valid``, ``pseudo_depth`` (use
    ``create_label_arrays``). On an exception the new group is removed and old labels stay.
    """
    path = store.path if isinstance(store, ShardStore) else Path(store)
    tmp = path / f".{LABELS_GROUP}{_PARTIAL}{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    g = zarr.open_group(tmp, mode="w", zarr_format=3)
    g.attrs.update(_jsonable(attrs))
    try:
        yield g
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    missing = [k for k in LABEL_ARRAYS if k not in {n for n, _ in g.arrays()}]
    if missing:
        shutil.rmtree(tmp, ignore_errors=True)
        raise ShardError(f"{path}: label arrays not written: {missing}")
    _fsync_dir(tmp)
    final = path / LABELS_GROUP
    if final.exists():
        old = path / f".{LABELS_GROUP}.old-{os.getpid()}"
        os.rename(final, old)
        os.rename(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, final)
    _fsync_dir(path)


def create_label_arrays(group: zarr.Group, n_frames: int, height: int, width: int) -> dict[str, zarr.Array]:
    """Create the label arrays (``eps`` (N,) f4, ``eps_valid`` (N,) bool, ``pseudo_depth`` (N,H,W) f4)."""
    dims = {"N": n_frames, "H": height, "W_": width}
    return {name: _create(group, name, tuple(dims[t] for t in tmpl), dtype)
            for name, (dtype, tmpl) in LABEL_ARRAYS.items()}


def clean_label_partials(path: str | Path) -> None:
    """Remove hidden label groups left by an interrupted label run."""
    for p in Path(path).iterdir():
        if p.name.startswith(f".{LABELS_GROUP}"):
            shutil.rmtree(p, ignore_errors=True)
