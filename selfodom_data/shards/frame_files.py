"""Per-frame arrays at codec speed: zarr's shard files written and read directly, frame by frame.

A per-frame array (``image``, ``lidar_depth``, ``pseudo_depth``) is stored by zarr's ``sharding_indexed``
codec with one frame per inner chunk and :data:`~.schema.FRAMES_PER_SHARD` frames per shard file. Such a
file is, in zarr 3's layout (``index_location: end``)::

    chunk_0 bytes | chunk_1 bytes | ... | index: (frames, 2) uint64 little-endian (offset, nbytes) | crc32c

where each chunk is the compressed frame followed, in format 3, by the little-endian crc32c of the
compressed bytes (zarr's ``crc32c`` codec), with chunks in frame order, a frame equal to the fill value
(0) not stored (offset = nbytes = 2**64 - 1), and a shard with no stored frame not written at all.
:class:`FrameStreamWriter` writes the same bytes as zarr's own writer (a test compares them) while frames
arrive: each frame is compressed when it is handed over, and a shard file is written as soon as its last
frame is in, so a build never waits for a final 64-frame block to compress. :class:`FrameReader` reads
frames with one file read and one decode per frame, without zarr's per-call machinery (about 1 ms per
chunk in zarr-python).

Both refuse arrays whose metadata is not this layout (:func:`frame_layout` returns None); callers then use
zarr, which reads every layout. Formats 1 and 2 (no chunk checksum) have this layout too: they are read
the same way, and a chunk that does not decode to one frame's bytes is reported like a checksum mismatch
(:class:`~.schema.CorruptChunkError`, one line naming store, array and frame).
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numcodecs
import numpy as np
import zarr

from .schema import CorruptChunkError

EMPTY = np.uint64(2**64 - 1)


@dataclass(frozen=True)
class FrameLayout:
    """What :class:`FrameStreamWriter` / :class:`FrameReader` need to know of one array."""

    path: Path  # the array's folder
    shape: tuple[int, ...]
    dtype: np.dtype
    frames_per_shard: int
    codec: Any  # a numcodecs codec (Zstd or Blosc) configured as the array's metadata says
    checksum: bool = False  # every chunk ends with the crc32c of its compressed bytes (format 3)

    def shard_file(self, s: int) -> Path:
        return self.path.joinpath("c", str(s), *(["0"] * (len(self.shape) - 1)))

    def frames_in(self, s: int) -> int:
        return min(self.frames_per_shard, self.shape[0] - s * self.frames_per_shard)

    @property
    def store(self) -> Path:
        """The sequence store holding the array (the nearest ``*.zarr`` folder above it)."""
        return next((p for p in self.path.parents if ".zarr" in p.name), self.path.parent)

    @property
    def name(self) -> str:
        """The array's path inside its store (``image``, ``labels/pseudo_depth``)."""
        return self.path.relative_to(self.store).as_posix()

    def encode(self, frame: np.ndarray) -> bytes:
        """One frame's chunk bytes: compressed, plus its crc32c when the layout has one (zarr's bytes)."""
        data = bytes(self.codec.encode(frame))
        return data + _crc32c(data) if self.checksum else data

    def decode(self, chunk: bytes, k: int) -> np.ndarray:
        """Frame ``k`` from its chunk bytes; a checksum mismatch or a chunk that does not decode to one
        frame raises :class:`~.schema.CorruptChunkError` naming store, array and frame."""
        if self.checksum:
            if len(chunk) < 4 or _crc32c(chunk[:-4]) != chunk[-4:]:
                raise self.corrupt(k, "chunk checksum mismatch")
            chunk = chunk[:-4]
        try:
            raw = self.codec.decode(chunk)
        except Exception as e:  # noqa: BLE001 - blosc/zstd raise RuntimeError/ValueError on bad input
            raise self.corrupt(k, f"chunk does not decode ({type(e).__name__})") from None
        view = np.frombuffer(raw, dtype=self.dtype)
        if view.size != int(np.prod(self.shape[1:])):
            raise self.corrupt(k, f"chunk decodes to {view.nbytes} bytes, not one frame")
        return view.reshape(self.shape[1:])

    def corrupt(self, k: int, what: str) -> CorruptChunkError:
        s = k // self.frames_per_shard
        where = self.shard_file(s).relative_to(self.store).as_posix()
        return CorruptChunkError(
            f"{self.store}: {self.name} frame {k}: {what} (shard file {where}); "
            f"`selfodom-data verify` lists every damaged chunk"
        )


def _numcodec(codec: Any) -> Any | None:
    """The numcodecs codec zarr itself runs for ``codec`` (zstd or blosc), or None."""
    d = codec.to_dict()
    cfg = dict(d.get("configuration") or {})
    if d["name"] == "zstd":
        return numcodecs.Zstd(level=int(cfg.get("level", 0)), checksum=bool(cfg.get("checksum", False)))
    if d["name"] == "blosc":
        shuffle = {"noshuffle": 0, "shuffle": 1, "bitshuffle": 2}[str(cfg["shuffle"])]
        return numcodecs.Blosc.from_config(
            {
                "cname": str(cfg["cname"]),
                "clevel": int(cfg["clevel"]),
                "shuffle": shuffle,
                "blocksize": int(cfg.get("blocksize", 0)),
                "typesize": int(cfg["typesize"]),
            }
        )
    return None


def frame_layout(array: zarr.Array, path: str | Path) -> FrameLayout | None:
    """The layout of ``array`` (stored at ``path``) if it is the per-frame layout above, else None."""
    m = array.metadata
    codecs: tuple[Any, ...] = tuple(getattr(m, "codecs", ()))
    if len(codecs) != 1 or type(codecs[0]).__name__ != "ShardingCodec":
        return None
    sh = codecs[0]
    shape = tuple(int(s) for s in array.shape)
    if len(shape) < 2 or tuple(sh.chunk_shape) != (1, *shape[1:]) or str(sh.index_location.value) != "end":
        return None
    index = [c.to_dict()["name"] for c in sh.index_codecs]
    inner = list(sh.codecs)
    names = [c.to_dict()["name"] for c in inner]
    checksum = names[2:] == ["crc32c"]
    if index != ["bytes", "crc32c"] or len(inner) != 2 + checksum or names[0] != "bytes":
        return None
    endian = getattr(inner[0], "endian", None)
    dtype = np.dtype(str(array.dtype))
    if dtype.itemsize > 1 and (endian is None or str(endian.value) != "little"):
        return None
    if array.fill_value != 0 or getattr(m.chunk_key_encoding, "separator", None) != "/":
        return None
    if getattr(m.chunk_key_encoding, "name", "default") != "default":
        return None
    codec = _numcodec(inner[1])
    if codec is None:
        return None
    per = int(m.chunk_grid.chunk_shape[0])
    if tuple(m.chunk_grid.chunk_shape[1:]) != shape[1:]:
        return None
    return FrameLayout(Path(path), shape, dtype.newbyteorder("<"), per, codec, checksum)


def _crc32c(data: bytes) -> bytes:
    """The 4 little-endian bytes of the crc32c of ``data`` (zarr's ``crc32c`` codec and shard index)."""
    import google_crc32c

    return np.array(google_crc32c.value(data), dtype="<u4").tobytes()


class FrameStreamWriter:
    """Write frames of one per-frame array as they arrive; bytes identical to zarr's writer.

    ``put(k, frame)`` compresses frame ``k`` at once (thread-safe; numcodecs releases the GIL) and writes
    its shard file when the shard's last frame is in; ``close()`` writes the shards still open (frames
    never put are the fill value). Frames may arrive in any order and be put again (the last wins).
    """

    def __init__(self, layout: FrameLayout):
        self.layout = layout
        self._chunks: dict[int, dict[int, bytes | None]] = {}
        self._done: set[int] = set()
        self._lock = threading.Lock()

    def put(self, k: int, frame: np.ndarray) -> None:
        lay = self.layout
        if not 0 <= k < lay.shape[0]:
            raise IndexError(f"{lay.path}: frame {k} outside 0..{lay.shape[0] - 1}")
        a = np.ascontiguousarray(frame, dtype=lay.dtype)
        if a.shape != lay.shape[1:]:
            raise ValueError(f"{lay.path}: frame shape {a.shape}, expected {lay.shape[1:]}")
        data = None if not np.any(a != 0) else lay.encode(a)
        s, i = divmod(k, lay.frames_per_shard)
        with self._lock:  # bookkeeping and file writes under one lock; the compression above runs in parallel
            if s in self._done:  # a rewrite of a flushed shard: reopen it with its stored chunks
                self._chunks[s] = self._read_back(s)
                self._done.discard(s)
            chunks = self._chunks.setdefault(s, {})
            chunks[i] = data
            if len(chunks) == lay.frames_in(s):
                self._flush(s)

    def _read_back(self, s: int) -> dict[int, bytes | None]:
        path = self.layout.shard_file(s)
        if not path.exists():
            return {i: None for i in range(self.layout.frames_in(s))}
        buf = path.read_bytes()
        index = parse_index(buf, self.layout, s)
        return {
            i: None if off == EMPTY else buf[int(off) : int(off) + int(nb)]
            for i, (off, nb) in enumerate(index[: self.layout.frames_in(s)])
        }

    def _flush(self, s: int) -> None:
        """Write shard ``s`` from its chunks (caller holds the lock)."""
        chunks = self._chunks.pop(s, None)
        if chunks is None:
            return
        self._done.add(s)
        lay = self.layout
        path = lay.shard_file(s)
        index = np.full((lay.frames_per_shard, 2), EMPTY, dtype="<u8")
        parts, off = [], 0
        for i in range(lay.frames_per_shard):
            data = chunks.get(i)
            if data is None:
                continue
            index[i] = (off, len(data))
            parts.append(data)
            off += len(data)
        if not parts:  # zarr writes no file for a shard without a stored chunk
            path.unlink(missing_ok=True)
            return
        raw = index.tobytes()
        parts += [raw, _crc32c(raw)]
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{threading.get_ident()}")
        with open(tmp, "wb") as f:
            f.write(b"".join(parts))
        os.replace(tmp, path)

    def close(self) -> None:
        """Write every shard that is still open (its missing frames stay the fill value)."""
        with self._lock:
            for s in sorted(self._chunks):
                self._flush(s)


def index_nbytes(layout: FrameLayout) -> int:
    """Bytes of a shard file's index and its crc32c (at the end of the file)."""
    return layout.frames_per_shard * 16 + 4


def parse_index(buf: bytes, layout: FrameLayout, s: int) -> np.ndarray:
    """The (frames, 2) offset/length index of shard ``s`` from the end of ``buf`` (the file or its tail);
    a short file, an index checksum mismatch or an entry outside the file raises
    :class:`~.schema.CorruptChunkError` naming store, array and the shard's frames."""
    per, n = layout.frames_per_shard, index_nbytes(layout)
    path = layout.shard_file(s)
    first, last = s * per, s * per + layout.frames_in(s) - 1
    where = f"{layout.store}: {layout.name} frames {first}..{last}"
    rel = path.relative_to(layout.store).as_posix()
    if len(buf) < n:
        raise CorruptChunkError(f"{where}: shard file {rel} of {len(buf)} bytes is shorter than its index")
    raw = buf[-n:-4]
    if _crc32c(raw) != buf[-4:]:
        raise CorruptChunkError(f"{where}: shard index checksum mismatch in {rel} (corrupt file)")
    index = np.frombuffer(raw, dtype="<u8").reshape(per, 2)
    return index


class FrameReader:
    """Frames ``[start, stop)`` of one per-frame array: one read and one decode per frame.

    Shard indexes are read once and kept. Not shared between processes (each DataLoader worker makes its
    own through :class:`~.reader.ShardStore`).
    """

    def __init__(self, layout: FrameLayout):
        self.layout = layout
        self._index: dict[int, np.ndarray | None] = {}

    def _shard_index(self, s: int) -> np.ndarray | None:
        if s not in self._index:
            path = self.layout.shard_file(s)
            if not path.exists():
                self._index[s] = None
            else:
                with open(path, "rb") as f:
                    size = f.seek(0, os.SEEK_END)
                    f.seek(max(0, size - index_nbytes(self.layout)))
                    tail = f.read()
                index = parse_index(tail, self.layout, s)
                used = index[index[:, 0] != EMPTY]
                if len(used) and int((used[:, 0] + used[:, 1]).max()) > size - index_nbytes(self.layout):
                    raise CorruptChunkError(
                        f"{self.layout.store}: {self.layout.name}: shard file "
                        f"{path.relative_to(self.layout.store).as_posix()} is shorter than its index says"
                    )
                self._index[s] = index
        return self._index[s]

    def read(self, start: int, stop: int) -> np.ndarray:
        lay = self.layout
        start, stop = max(0, int(start)), min(lay.shape[0], int(stop))
        out = np.zeros((max(stop - start, 0), *lay.shape[1:]), dtype=lay.dtype)
        per = lay.frames_per_shard
        handle: tuple[int, Any] | None = None
        try:
            for k in range(start, stop):
                s, i = divmod(k, per)
                index = self._shard_index(s)
                if index is None or index[i, 0] == EMPTY:
                    continue
                if handle is None or handle[0] != s:
                    if handle is not None:
                        handle[1].close()
                    handle = (s, open(lay.shard_file(s), "rb"))
                off, nb = (int(v) for v in index[i])
                f = handle[1]
                f.seek(off)
                out[k - start] = lay.decode(f.read(nb), k)
        finally:
            if handle is not None:
                handle[1].close()
        return out
