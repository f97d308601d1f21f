"""Check a SHARDS root against ``index.json`` and the format, chunk by chunk (``selfodom-data verify``).

What is checked, per complete store (``<dataset>/<sequence>.zarr``):

* ``index.json``: present and readable, lists every complete store and no missing one, and its fields
  (frames, windows, split, source, format_version) equal the store's;
* the group: ``zarr.json`` readable, ``format`` / ``format_version`` / required attributes;
* every array of the format (and the ``labels`` group when present): present, readable metadata, dtype,
  shape (from the frame count, the image size, m and the window count), the per-frame chunk layout;
* every chunk (``quick``: every shard index, the first, last and ``sample`` random frames of each
  per-frame array, and the small arrays whole): read, its crc32c checked (format 3) and decoded to one
  chunk's bytes; format 1 and 2 chunks carry no checksum and are decoded only (said in the notes);
* values the writer guarantees: ``timestamp`` and ``frame_index`` increasing, ``window_start`` inside the
  frames, and (format 2+, full check) ``lidar_returns`` equal to the returns of the decoded
  ``lidar_depth`` frames, which also catches damage that decodes.

Each problem comes with the command that repairs it: rebuild the store (``build ... --overwrite``),
relabel it (``label ... --overwrite``) or rebuild ``index.json``. Nothing is written. Numpy and zarr only.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from .frame_files import EMPTY, FrameLayout, frame_layout, index_nbytes, parse_index
from .index import read_index
from .lock import holder
from .reader import ShardStore
from .schema import (
    ARRAYS,
    CHECKSUM_VERSIONS,
    INDEX_NAME,
    LABEL_ARRAYS,
    LABELS_GROUP,
    PARTIAL,
    PER_FRAME_IMAGES,
    REQUIRED_ATTRS,
    STATS_ARRAYS,
    WRITE_PIPELINE,
    CorruptChunkError,
    ShardError,
)

#: arrays whose first axis counts frames, frame intervals or windows (the "frames" column)
FRAME_AXIS = {
    n for n, (_, t) in {**ARRAYS, **STATS_ARRAYS, **LABEL_ARRAYS}.items() if t and t[0] in ("N", "I", "W")
} | {f"{LABELS_GROUP}/{n}" for n in LABEL_ARRAYS}


@dataclass(frozen=True)
class Problem:
    """One thing wrong: where (``kitti/09`` or ``index.json``), which array and frames, what, and the
    command that repairs it."""

    store: str
    array: str
    frames: str
    what: str
    repair: str


@dataclass
class VerifyResult:
    root: Path
    quick: bool
    stores: list[str] = field(default_factory=list)
    chunks: int = 0  # chunks read and decoded
    checksummed: int = 0  # of them, chunks whose crc32c was checked
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def clean(self) -> bool:
        return not self.problems

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["root"] = str(self.root)
        d["clean"] = self.clean
        return d


def reindex_command(root: Path) -> str:
    return f"python3 -c \"from selfodom_data.shards import rebuild_index; rebuild_index('{root}')\""


def rebuild_command(root: Path, attrs: dict[str, Any], dataset: str, sequence: str) -> str:
    """The build command that rewrites one store (the raw root is the user's: ``RAW``)."""
    from selfodom_data.datasets import find_dataset  # the registry (lazy: light, but not needed to read)

    ds = find_dataset(dataset)
    sel = ds.rebuild_selection(sequence, attrs) if ds is not None else f"-s {sequence}"
    return f"selfodom-data build {dataset} RAW --out {root} {sel} --overwrite"


def relabel_command(root: Path, store: Path, sequence: str) -> str:
    model = "MODEL"
    try:
        model = str(json.loads((store / LABELS_GROUP / "zarr.json").read_text())["attributes"]["model_file"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return f"selfodom-data label {root} --sequence {sequence} --depth-model {model} --overwrite"


def _span(a: int, b: int) -> str:
    return str(a) if a == b else f"{a}..{b}"


class _StoreCheck:
    """The checks of one store; problems go to ``result``."""

    def __init__(self, root: Path, path: Path, result: VerifyResult, quick: bool, sample: int):
        self.root, self.path, self.result, self.quick, self.sample = root, path, result, quick, sample
        self.name = path.relative_to(root).as_posix().removesuffix(".zarr")
        self.dataset, _, self.sequence = self.name.partition("/")
        self.attrs: dict[str, Any] = {}
        self.store: ShardStore | None = None
        self.rng = np.random.default_rng(0)
        self.lidar_counts: dict[int, int] = {}

    def problem(self, array: str, frames: str, what: str, labels: bool = False) -> None:
        if labels:
            repair = relabel_command(self.root, self.path, self.sequence)
        else:
            repair = rebuild_command(self.root, self.attrs, self.dataset, self.sequence)
            if (self.path / LABELS_GROUP / "zarr.json").exists():
                repair += " (then relabel)"
        self.result.problems.append(Problem(self.name, array, frames, what, repair))

    # ------------------------------------------------------------------------------------ metadata
    def open(self) -> bool:
        try:
            self.attrs = dict(json.loads((self.path / "zarr.json").read_text()).get("attributes") or {})
        except (OSError, ValueError, AttributeError) as e:
            self.problem("", "", f"zarr.json unreadable ({type(e).__name__}: {str(e).splitlines()[0]})")
            return False
        try:
            self.store = ShardStore(self.path)
        except ShardError as e:
            self.problem("", "", str(e).replace(f"{self.path}: ", ""))
            return False
        missing = [k for k in REQUIRED_ATTRS if k not in self.attrs]
        if missing:
            self.problem("", "", f"zarr.json: attributes missing: {missing}")
        return True

    def _int_attr(self, key: str) -> int | None:
        v = self.attrs.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            self.problem("", "", f"zarr.json: attribute {key}={v!r} is not a non-negative integer")
            return None
        return v

    def _open_array(self, name: str, labels: bool = False) -> zarr.Array | None:
        meta = self.path / name / "zarr.json"
        if not meta.exists():
            self.problem(name, "", "array missing", labels)
            return None
        try:  # zarr's own pipeline: zarrs skips the crc32c of chunks it decodes only in part
            with zarr.config.set({"codec_pipeline.path": WRITE_PIPELINE}):
                arr = zarr.open_array(self.path / name, mode="r", zarr_format=3)
        except Exception as e:  # noqa: BLE001 - any metadata zarr refuses
            self.problem(name, "", f"{name}/zarr.json unreadable ({type(e).__name__})", labels)
            return None
        return arr

    def arrays(self) -> list[tuple[str, zarr.Array, bool]]:
        """Check presence, dtype and shape of every array; returns those fit for the chunk pass."""
        assert self.store is not None
        h, w = self._int_attr("height"), self._int_attr("width")
        m = self._int_attr("imu_samples_per_interval")
        opened: dict[str, zarr.Array] = {}
        table = dict(ARRAYS)
        if int(self.attrs.get("format_version", 1)) >= 2:
            table.update(STATS_ARRAYS)
        for name in table:
            a = self._open_array(name)
            if a is not None:
                opened[name] = a
        n = int(opened["timestamp"].shape[0]) if "timestamp" in opened else None
        c = int(opened["image"].shape[-1]) if "image" in opened and opened["image"].ndim == 4 else None
        n_win = int(opened["window_start"].shape[0]) if "window_start" in opened else None
        dims = {"N": n, "I": None if n is None else max(n - 1, 0), "H": h, "W_": w, "C": c, "m": m}
        dims |= {"W": n_win, "3": 3, "4": 4, "6": 6}
        out = [(k, a, False) for k, a in opened.items() if self._shape_ok(k, a, table[k], dims, False)]
        if c is not None and c not in (1, 3):
            self.problem("image", "", f"{c} channels (the format has 1 or 3)")
        if (self.path / LABELS_GROUP / "zarr.json").exists():
            try:
                zarr.open_group(self.path / LABELS_GROUP, mode="r", zarr_format=3)
            except Exception as e:  # noqa: BLE001
                self.problem(LABELS_GROUP, "", f"labels/zarr.json unreadable ({type(e).__name__})", True)
                return out
            for name, spec in LABEL_ARRAYS.items():
                full = f"{LABELS_GROUP}/{name}"
                a = self._open_array(full, labels=True)
                if a is not None and self._shape_ok(full, a, spec, dims, True):
                    out.append((full, a, True))
        for p in sorted(self.path.glob(f".{LABELS_GROUP}*")):
            self.result.notes.append(f"{self.name}: {p.name}: leftover of an interrupted label run")
        return out

    def _shape_ok(
        self, name: str, a: zarr.Array, spec: tuple[str, tuple[str, ...]], dims: dict, labels: bool
    ) -> bool:
        dtype, tmpl = spec
        ok = True
        if str(a.dtype) != dtype:
            self.problem(name, "", f"dtype {a.dtype}, the format says {dtype}", labels)
            ok = False
        want = tuple(dims.get(t) for t in tmpl)
        if None not in want and tuple(a.shape) != want:
            self.problem(name, "", f"shape {tuple(a.shape)}, expected {want}", labels)
            ok = False
        return ok

    # -------------------------------------------------------------------------------------- chunks
    def planned(self, arrays: list[tuple[str, zarr.Array, bool]]) -> int:
        """How many chunks the chunk pass will read (for the progress bar)."""
        total = 0
        for name, a, _ in arrays:
            n = int(a.shape[0]) if a.ndim else 1
            lay = self._layout(name, a)
            if lay is not None:
                total += min(n, self.sample + 2) if self.quick else n
            else:
                total += max(1, -(-n // max(1, int(a.chunks[0])))) if a.ndim and n else (0 if a.ndim else 1)
        return total

    def _layout(self, name: str, a: zarr.Array) -> FrameLayout | None:
        base = name.rsplit("/", 1)[-1]
        return frame_layout(a, self.path / name) if base in PER_FRAME_IMAGES else None

    def chunks(self, arrays: list[tuple[str, zarr.Array, bool]], tick: Callable[[int], None]) -> None:
        version = int(self.attrs.get("format_version", 1))
        if version not in CHECKSUM_VERSIONS:
            self.result.notes.append(
                f"{self.name}: format {version} has no chunk checksums: its chunks were decoded, not "
                "checksummed (damage that still decodes is caught only by the value checks)"
            )
        values: dict[str, np.ndarray] = {}
        for name, a, labels in arrays:
            lay = self._layout(name, a)
            if name.rsplit("/", 1)[-1] in PER_FRAME_IMAGES and lay is None:
                self.problem(name, "", "not the format's chunk layout (one frame per chunk, 64 per shard)")
            if lay is not None:
                self._frames(name, lay, labels, tick)
            else:
                v = self._zarr_chunks(name, a, labels, tick)
                if v is not None:
                    values[name] = v
        self._values(values)

    def _frames(self, name: str, lay: FrameLayout, labels: bool, tick: Callable[[int], None]) -> None:
        n, per = lay.shape[0], lay.frames_per_shard
        wanted = set(range(n))
        if self.quick and n > self.sample + 2:
            wanted = {0, n - 1, *(int(k) for k in self.rng.choice(n, self.sample, replace=False))}
        for s in range(-(-n // per)):
            first, last = s * per, s * per + lay.frames_in(s) - 1
            mine = sorted(k for k in wanted if first <= k <= last)
            path = lay.shard_file(s)
            if not path.exists():  # zarr reads it as 64 frames of zeros: never what a builder wrote
                self.problem(name, _span(first, last), "shard file missing (frames read as 0)", labels)
                tick(len(mine))
                continue
            buf = path.read_bytes() if not self.quick else None
            try:
                if buf is None:
                    with open(path, "rb") as f:
                        size = f.seek(0, 2)
                        f.seek(max(0, size - index_nbytes(lay)))
                        index = parse_index(f.read(), lay, s)
                else:
                    size = len(buf)
                    index = parse_index(buf, lay, s)
            except CorruptChunkError as e:
                self.problem(name, _span(first, last), _short(e, lay), labels)
                tick(len(mine))
                continue
            body = size - index_nbytes(lay)
            for k in mine:
                off, nb = (int(v) for v in index[k - first])
                if index[k - first, 0] == EMPTY:
                    self._count(name, k, 0)
                    tick(1)
                    continue
                if off + nb > body:
                    self.problem(name, str(k), "chunk lies outside its shard file (truncated)", labels)
                    tick(1)
                    continue
                if buf is None:
                    with open(path, "rb") as f:
                        f.seek(off)
                        chunk = f.read(nb)
                else:
                    chunk = buf[off : off + nb]
                try:
                    frame = lay.decode(chunk, k)
                    self.result.chunks += 1
                    self.result.checksummed += int(lay.checksum)
                    self._count(name, k, int(np.count_nonzero(frame > 0)))
                except CorruptChunkError as e:
                    self.problem(name, str(k), _short(e, lay), labels)
                tick(1)

    def _count(self, name: str, k: int, returns: int) -> None:
        if name == "lidar_depth":
            self.lidar_counts[k] = returns

    def _zarr_chunks(
        self, name: str, a: zarr.Array, labels: bool, tick: Callable[[int], None]
    ) -> np.ndarray | None:
        if a.ndim == 0 or a.shape[0] == 0:
            tick(0 if a.ndim else 1)
            return np.asarray(a[...]) if a.ndim == 0 else np.zeros(a.shape, a.dtype)
        step = max(1, int(a.chunks[0]))
        parts, bad = [], False
        version = int(self.attrs.get("format_version", 1))
        for i in range(0, int(a.shape[0]), step):
            j = min(int(a.shape[0]), i + step)
            try:
                parts.append(np.asarray(a[i:j]))
                self.result.chunks += 1
                self.result.checksummed += int(version in CHECKSUM_VERSIONS)
            except (ValueError, RuntimeError) as e:
                what = "chunk checksum mismatch" if "checksum" in str(e) else f"chunk does not decode ({e})"
                rows = _span(i, j - 1) if name in FRAME_AXIS else ""  # frames, intervals or windows
                self.problem(name, rows, what, labels)
                bad = True
            tick(1)
        return None if bad else np.concatenate(parts)

    def _values(self, v: dict[str, np.ndarray]) -> None:
        for name in ("timestamp", "frame_index"):
            x = v.get(name)
            if x is not None and len(x) > 1:
                bad = np.flatnonzero(~(np.diff(x.astype(np.float64)) > 0))
                if len(bad):
                    self.problem(name, str(int(bad[0]) + 1), f"not increasing at frame {int(bad[0]) + 1}")
        ws, n = v.get("window_start"), len(v["timestamp"]) if "timestamp" in v else None
        wl = self.attrs.get("window_length")
        if ws is not None and n is not None and isinstance(wl, int) and len(ws):
            out = np.flatnonzero((ws < 0) | (ws > n - wl))
            if len(out):
                self.problem("window_start", "", f"window {int(out[0])} starts at {int(ws[out[0]])}, outside")
        lr = v.get("lidar_returns")
        if lr is not None and not self.quick:
            for k in range(len(lr)):
                got = self.lidar_counts.get(k)
                if got is not None and got != int(lr[k]) and not self._frame_reported("lidar_depth", k):
                    self.problem(
                        "lidar_depth", str(k), f"{got} LIDAR returns, lidar_returns says {int(lr[k])}"
                    )

    def _frame_reported(self, array: str, k: int) -> bool:
        for p in self.result.problems:
            if p.store == self.name and p.array == array and p.frames:
                a, _, b = p.frames.partition("..")
                if int(a) <= k <= int(b or a):
                    return True
        return False


def _short(e: CorruptChunkError, lay: FrameLayout) -> str:
    """The error's message without the store and array it starts with (they have their own columns)."""
    msg = str(e).split("; `selfodom-data verify`")[0]
    head = f"{lay.store}: {lay.name} "
    if msg.startswith(head):
        msg = msg[len(head) :]
        msg = msg.split(": ", 1)[1] if msg.startswith("frame") else msg
    return msg


def complete_stores(root: Path) -> list[Path]:
    """Every ``<dataset>/<sequence>.zarr`` folder under ``root`` (hidden work folders excluded)."""
    return [
        sp
        for ds in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
        for sp in sorted(ds.glob("*.zarr"))
        if not sp.name.startswith(".") and sp.is_dir()
    ]


def verify_shards(
    root: str | Path,
    *,
    quick: bool = False,
    sample: int = 8,
    start: Callable[[int], None] | None = None,
    tick: Callable[[int], None] | None = None,
) -> VerifyResult:
    """Check the root (see the module docstring). ``start(total)`` is called once with the number of
    chunks to read and ``tick(n)`` as they are read (a progress bar). Raises ShardError when ``root`` is
    not a directory; everything else is a :class:`Problem` of the result."""
    root = Path(root)
    if not root.is_dir():
        raise ShardError(f"{root}: no such SHARDS directory")
    res = VerifyResult(root, quick)
    busy = holder(root)
    if busy:
        res.notes.append(
            f"a writer holds the root ({busy.get('command')}, pid {busy.get('pid')}): stores it has not "
            "committed yet are not checked"
        )
    on_disk = complete_stores(root)
    reindex = reindex_command(root)
    entries = None
    if not (root / INDEX_NAME).exists():
        res.problems.append(Problem(INDEX_NAME, "", "", "missing", reindex))
    else:
        try:
            entries = read_index(root)
        except ShardError as e:
            res.problems.append(Problem(INDEX_NAME, "", "", str(e).split(": ", 1)[-1], reindex))
    checks = [_StoreCheck(root, sp, res, quick, sample) for sp in on_disk]
    opened = [c for c in checks if c.open()]
    res.stores = [c.name for c in checks]
    if entries is not None:
        _check_index(root, entries, {c.path: c for c in opened}, on_disk, res, reindex)
    for ds in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        for p in sorted(ds.iterdir()):
            if p.name.startswith(".") and (PARTIAL in p.name or ".old-" in p.name):
                res.notes.append(f"{ds.name}/{p.name}: work folder of a running or interrupted writer")
    plans = [(c, c.arrays()) for c in opened]
    if start is not None:
        start(sum(c.planned(a) for c, a in plans))
    for c, arrays in plans:
        c.chunks(arrays, tick or (lambda n: None))
    return res


def _check_index(
    root: Path,
    entries: list,
    opened: dict[Path, _StoreCheck],
    on_disk: list[Path],
    res: VerifyResult,
    reindex: str,
) -> None:
    listed = {(root / e.path).resolve(): e for e in entries}
    for e in entries:
        if not (root / e.path / "zarr.json").exists():
            what = f"lists {e.dataset}/{e.sequence} at {e.path}: no store there"
            res.problems.append(Problem(INDEX_NAME, "", "", what, reindex))
    for sp in on_disk:
        c = opened.get(sp)
        e = listed.get(sp.resolve())
        if c is None or c.store is None:
            continue
        if e is None:
            res.problems.append(Problem(INDEX_NAME, "", "", f"does not list the store {c.name}", reindex))
            continue
        st = c.store
        try:
            have = {
                "dataset": st.attrs.get("dataset"),
                "sequence": st.attrs.get("sequence"),
                "split": st.attrs.get("split"),
                "source": st.attrs.get("source"),
                "format_version": int(st.attrs.get("format_version", -1)),
                "frames": int(st.array("timestamp").shape[0]),
                "windows": int(st.array("window_start").shape[0]),
            }
        except (ShardError, ValueError, TypeError):
            continue  # the store's own problems are reported by its checks
        for k, v in have.items():
            if getattr(e, k) != v:
                what = f"{c.name}: {k}={getattr(e, k)!r}, the store has {v!r}"
                res.problems.append(Problem(INDEX_NAME, "", "", what, reindex))
