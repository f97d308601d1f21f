"""Codec choice per shard array, by measurement: write ms/frame, read ms/window, bytes/frame.

    python benchmarks/shard_codecs.py [--real-root ../shared/real_data/kitti_raw_sample] [--frames 64]

Data: the 20 real frames of drive 0052 built to 832x256 (uint8 RGB ``image``, sparse float32
``lidar_depth``) and a dense float32 ``pseudo_depth`` made from them the way a network's output looks
(LIDAR filled by dilation, then smoothed: every float carries full mantissa noise), cycled to ``--frames``
frames (one 64-frame shard file). Each candidate writes the arrays with zarr's default writer (one shard per
array) and reads random 5-frame windows back through zarr and through the direct reader the trainer uses
(``selfodom_data.shards.frame_files``). Single thread; best of 3. Then the per-chunk checksum of format 3
(crc32c codec against zstd's frame checksum), and the write path of one frame, split into the codec and
the writer around it, for formats 1, 2 and 3.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec, ZstdCodec

REAL = Path(__file__).resolve().parent.parent.parent / "shared" / "real_data" / "kitti_raw_sample"


def _blosc(cname: str, level: int, shuffle: str, one_block: bool = False):
    def make(name: str, shape: tuple[int, ...], dtype: str):
        item = np.dtype(dtype).itemsize
        sh = shuffle if item > 1 or shuffle == "bitshuffle" else "noshuffle"
        block = int(np.prod(shape[1:])) * item if one_block else 0
        return BloscCodec(cname=cname, clevel=level, shuffle=sh, typesize=item, blocksize=block)

    return make


def _format2(name: str, shape: tuple[int, ...], dtype: str):
    from selfodom_data.shards.schema import compressor

    return compressor(name, shape, dtype)


def _format3(name: str, shape: tuple[int, ...], dtype: str):
    from selfodom_data.shards.schema import compressors

    return compressors(name, shape, dtype)


CANDIDATES = {
    "zstd 3 (format 1)": lambda *a: ZstdCodec(level=3),
    "zstd 1": lambda *a: ZstdCodec(level=1),
    "blosc lz4 byte-shuffle": _blosc("lz4", 5, "shuffle"),
    "blosc lz4 bit-shuffle, 1 block": _blosc("lz4", 5, "bitshuffle", True),
    "blosc zstd 1 byte-shuffle": _blosc("zstd", 1, "shuffle"),
    "blosc zstd 1 byte-shuffle, 1 block": _blosc("zstd", 1, "shuffle", True),
    "blosc zstd 1 bit-shuffle": _blosc("zstd", 1, "bitshuffle"),
    "blosc zstd 1 bit-shuffle, 1 block": _blosc("zstd", 1, "bitshuffle", True),
    "blosc zstd 3 bit-shuffle, 1 block": _blosc("zstd", 3, "bitshuffle", True),
    "format 2 choice": _format2,
    "**format 3 (format 2 + crc32c per chunk)**": _format3,
}


def _shuffle(a: np.dtype) -> str:
    return "shuffle" if a.itemsize > 1 else "noshuffle"


def frames(real: Path, n: int, work: Path) -> dict[str, np.ndarray]:
    import cv2

    from selfodom_data.datasets.kitti.build import build_kitti
    from selfodom_data.shards import open_stores

    build_kitti(real, work / "real", drives=["2011_09_26_drive_0052"], progress=False, summary=False)
    s = open_stores(work / "real")[0]
    img, lid = s["image"], s["lidar_depth"]
    dense = []
    for d in lid:
        f = d.copy()
        for _ in range(6):
            grown = cv2.dilate(f, np.ones((5, 5), np.uint8))
            f = np.where(f > 0, f, grown)
        f[f == 0] = 80.0
        dense.append(cv2.GaussianBlur(f, (7, 7), 2.0).astype(np.float32))
    idx = np.arange(n) % len(img)
    return {"image": img[idx], "lidar_depth": lid[idx], "pseudo_depth": np.stack(dense)[idx]}


def measure(label: str, kind: str, codec, data: np.ndarray, work: Path, reps: int = 3) -> dict:
    from selfodom_data.shards.frame_files import FrameReader, frame_layout
    from selfodom_data.shards.schema import WRITE_PIPELINE

    n = len(data)
    best_w, best_r, best_d = float("inf"), float("inf"), float("inf")
    rng = np.random.default_rng(0)
    for r in range(reps):
        p = work / f"c{r}.zarr"
        shutil.rmtree(p, ignore_errors=True)
        with zarr.config.set({"codec_pipeline.path": WRITE_PIPELINE, "threading.max_workers": 1}):
            g = zarr.open_group(p, mode="w", zarr_format=3)
            a = g.create_array(
                name="x",
                shape=data.shape,
                dtype=data.dtype,
                chunks=(1, *data.shape[1:]),
                shards=data.shape,
                compressors=codec(kind, data.shape, str(data.dtype)),
                fill_value=0,
            )
            t = time.perf_counter()
            a[...] = data
            best_w = min(best_w, time.perf_counter() - t)
        a = zarr.open_array(p / "x", mode="r")
        starts = rng.integers(0, n - 5, 16)
        t = time.perf_counter()
        for s in starts:
            a[s : s + 5]
        best_r = min(best_r, (time.perf_counter() - t) / len(starts))
        reader = FrameReader(frame_layout(a, p / "x"))
        t = time.perf_counter()
        for s in starts:
            reader.read(s, s + 5)
        best_d = min(best_d, (time.perf_counter() - t) / len(starts))
    size = sum(
        f.stat().st_size for f in (work / "c0.zarr" / "x").rglob("*") if f.is_file() and "c" in f.parts
    )
    assert np.array_equal(zarr.open_array(work / "c0.zarr" / "x", mode="r")[...], data)
    return {
        "codec": label,
        "write ms/frame (zarr)": 1e3 * best_w / n,
        "read ms/window (zarr)": 1e3 * best_r,
        "read ms/window (direct)": 1e3 * best_d,
        "KB/frame": size / n / 1024,
    }


def write_paths(arrays: dict[str, np.ndarray], work: Path, reps: int = 3) -> list[dict]:
    """Where the write time of one frame (image + lidar_depth) goes: codec alone vs zarr's writer vs the
    streaming writer, format 1 (zstd 3) and format 2 codecs. ms per frame, best of ``reps``."""
    import numcodecs

    from selfodom_data.shards.frame_files import FrameStreamWriter, _numcodec, frame_layout
    from selfodom_data.shards.schema import WRITE_PIPELINE, chunking, compressor, compressors

    names = ("image", "lidar_depth")
    n = len(arrays["image"])

    def v1(name: str, shape: tuple[int, ...], dtype: str):
        return (ZstdCodec(level=3),)

    def choose2(name: str, shape: tuple[int, ...], dtype: str):
        return (compressor(name, shape, dtype),)

    def choose3(name: str, shape: tuple[int, ...], dtype: str):
        return compressors(name, shape, dtype)

    def best(fn) -> float:
        out = float("inf")
        for _ in range(reps):
            t = time.perf_counter()
            fn()
            out = min(out, time.perf_counter() - t)
        return 1e3 * out / n

    def codec_only(choose) -> float:
        import google_crc32c

        def run() -> None:
            for k in names:
                chain = choose(k, arrays[k].shape, str(arrays[k].dtype))
                c = _numcodec(chain[0])
                for f in arrays[k]:
                    data = c.encode(np.ascontiguousarray(f))
                    if len(chain) > 1:
                        google_crc32c.value(data)

        return best(run)

    def make(choose, tag: str) -> dict[str, zarr.Array]:
        p = work / f"w_{tag}.zarr"
        shutil.rmtree(p, ignore_errors=True)
        g = zarr.open_group(p, mode="w", zarr_format=3)
        with zarr.config.set({"codec_pipeline.path": WRITE_PIPELINE}):
            return {
                k: g.create_array(
                    name=k,
                    shape=arrays[k].shape,
                    dtype=arrays[k].dtype,
                    compressors=choose(k, arrays[k].shape, str(arrays[k].dtype)),
                    fill_value=0,
                    **chunking(k, arrays[k].shape),
                )
                for k in names
            }

    def zarr_write(choose, tag: str) -> float:
        def run() -> None:
            a = make(choose, tag)
            with zarr.config.set({"codec_pipeline.path": WRITE_PIPELINE, "threading.max_workers": 1}):
                for k in names:
                    a[k][...] = arrays[k]

        return best(run)

    def stream_write(choose, tag: str) -> float:
        def run() -> None:
            a = make(choose, tag)
            ws = {k: FrameStreamWriter(frame_layout(a[k], work / f"w_{tag}.zarr" / k)) for k in names}
            for i in range(n):
                for k in names:
                    ws[k].put(i, arrays[k][i])
            for w in ws.values():
                w.close()

        return best(run)

    numcodecs.blosc.use_threads = False
    rows = []
    formats = (("1 (zstd 3)", v1), ("2 (per-array codecs)", choose2), ("3 (2 + crc32c per chunk)", choose3))
    for fmt, choose in formats:
        c = codec_only(choose)
        z = zarr_write(choose, f"z{fmt[0]}")
        st = stream_write(choose, f"s{fmt[0]}")
        rows.append(
            {
                "format": fmt,
                "codec alone ms/frame": c,
                "zarr writer ms/frame": z,
                "zarr overhead (pipeline, sharding, index, crc32c) ms": z - c,
                "streaming writer ms/frame": st,
                "its overhead ms": st - c,
            }
        )
    return rows


def checksum_costs(arrays: dict[str, np.ndarray], work: Path, reps: int = 3) -> list[dict]:
    """The per-chunk checksum of format 3, by measurement: zarr's ``crc32c`` codec after the compressor
    against zstd's frame checksum (xxhash64 of the decompressed frame, checked by zstd itself). Streaming
    writer ms/frame, direct reader ms per 5-frame window (checksum verified), KB/frame; one thread."""
    import numcodecs

    from selfodom_data.shards.frame_files import FrameReader, FrameStreamWriter, _numcodec, frame_layout
    from selfodom_data.shards.schema import WRITE_PIPELINE, chunking, compressor

    numcodecs.blosc.use_threads = False
    rows = []
    for kind, data in arrays.items():
        base = compressor(kind, data.shape, str(data.dtype))
        level = 3 if kind == "lidar_depth" else 1
        cands = {
            "format 2 codec, no checksum": (base,),
            "format 2 codec + crc32c (format 3)": (base, zarr.codecs.Crc32cCodec()),
            f"zstd {level}, no checksum": (ZstdCodec(level=level),),
            f"zstd {level} + frame checksum": (ZstdCodec(level=level, checksum=True),),
        }
        for label, chain in cands.items():
            best_w = best_r = float("inf")
            rng = np.random.default_rng(0)
            for r in range(reps):
                p = work / f"ck{r}.zarr"
                shutil.rmtree(p, ignore_errors=True)
                g = zarr.open_group(p, mode="w", zarr_format=3)
                with zarr.config.set({"codec_pipeline.path": WRITE_PIPELINE}):
                    a = g.create_array(
                        name="x",
                        shape=data.shape,
                        dtype=data.dtype,
                        compressors=chain,
                        fill_value=0,
                        **chunking(kind, data.shape),
                    )
                w = FrameStreamWriter(frame_layout(a, p / "x"))
                t = time.perf_counter()
                for i in range(len(data)):
                    w.put(i, data[i])
                w.close()
                best_w = min(best_w, time.perf_counter() - t)
                a = zarr.open_array(p / "x", mode="r")
                reader = FrameReader(frame_layout(a, p / "x"))
                starts = rng.integers(0, len(data) - 5, 16)
                t = time.perf_counter()
                for s0 in starts:
                    reader.read(s0, s0 + 5)
                best_r = min(best_r, (time.perf_counter() - t) / len(starts))
            size = sum(f.stat().st_size for f in (work / "ck0.zarr" / "x" / "c").rglob("*") if f.is_file())
            crc_us = float("nan")
            if len(chain) > 1:  # the crc32c alone, over the compressed chunks (what the codec adds)
                import google_crc32c

                chunks = [bytes(_numcodec(chain[0]).encode(np.ascontiguousarray(f))) for f in data]
                crc_us = float("inf")
                for _ in range(reps):
                    t = time.perf_counter()
                    for c in chunks:
                        google_crc32c.value(c)
                    crc_us = min(crc_us, 1e6 * (time.perf_counter() - t) / len(chunks))
            rows.append(
                {
                    "array": kind,
                    "codec": label,
                    "write ms/frame (streaming)": 1e3 * best_w / len(data),
                    "read ms/window (direct)": 1e3 * best_r,
                    "KB/frame": size / len(data) / 1024,
                    "crc32c alone us/frame": crc_us,
                }
            )
    return rows


def zarrs_reproducible(data: np.ndarray, work: Path, runs: int = 3) -> str:
    """Whether the ``zarrs`` pipeline writes the same shard bytes every time (it does not: chunk order)."""
    import hashlib

    try:
        import zarrs  # noqa: F401
    except ImportError:
        return "zarrs not installed"
    from selfodom_data.shards.schema import WRITE_PIPELINE, chunking, compressors

    digests = []
    for pipe in [WRITE_PIPELINE] + ["zarrs.ZarrsCodecPipeline"] * runs:
        p = work / "repro.zarr"
        shutil.rmtree(p, ignore_errors=True)
        with zarr.config.set({"codec_pipeline.path": pipe}):
            g = zarr.open_group(p, mode="w", zarr_format=3)
            a = g.create_array(
                name="x",
                shape=data.shape,
                dtype=data.dtype,
                compressors=compressors("image", data.shape, str(data.dtype)),
                fill_value=0,
                **chunking("image", data.shape),
            )
            a[...] = data
        f = p / "x" / "c" / "0" / "0" / "0" / "0"
        digests.append(hashlib.sha256(f.read_bytes()).hexdigest()[:12])
    same = "reproducible" if len(set(digests[1:])) == 1 else "NOT reproducible"
    equal = "equal" if digests[1] == digests[0] else "not equal"
    return f"zarr's writer {digests[0]}; zarrs x{runs}: {', '.join(digests[1:])} -> {same}, {equal} to zarr's"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--real-root", type=Path, default=REAL)
    ap.add_argument("--frames", type=int, default=64)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_codecs_"))
    try:
        arrays = frames(args.real_root, args.frames, work)
        for kind, data in arrays.items():
            print(f"\n{kind} {data.dtype} {data.shape[1:]} ({data[0].nbytes / 1024:.0f} KB raw per frame)\n")
            cols = ("codec", "write ms/frame (zarr)", "read ms/window (zarr)", "read ms/window (direct)")
            cols += ("KB/frame",)
            print("| " + " | ".join(cols) + " |")
            print("|---|---|---|---|---|")
            for name, codec in CANDIDATES.items():
                r = measure(name, kind, codec, data, work)
                cells = (f"{v:.2f}" if isinstance(v, float) else str(v) for v in r.values())
                print("| " + " | ".join(cells) + " |")
            if kind == "pseudo_depth":  # a narrower type: half the raw bytes, 0.05 % relative steps
                half = data.astype(np.float16)
                err = float(np.max(np.abs(half.astype(np.float32) - data) / np.maximum(data, 1e-6)))
                r = measure(
                    f"float16 + format 2 codec (max rel. error {err:.1e})", kind, _format2, half, work
                )
                cells = (f"{v:.2f}" if isinstance(v, float) else str(v) for v in r.values())
                print("| " + " | ".join(cells) + " |")
        rows = checksum_costs(arrays, work)
        print("\nPer-chunk checksum: crc32c codec vs zstd frame checksum (streaming writer, direct reader)\n")
        print("| " + " | ".join(rows[0]) + " |")
        print("|" + "---|" * len(rows[0]))
        for r in rows:
            cells = (f"{v:.2f}" if isinstance(v, float) else str(v) for v in r.values())
            print("| " + " | ".join(cells) + " |")
        repro = zarrs_reproducible(arrays["image"], work)
        print(f"\nByte reproducibility of the writers (image shard): {repro}")
        rows = write_paths(arrays, work)
        print("\nWrite path of one frame (image + lidar_depth, 64-frame shards, one thread)\n")
        print("| " + " | ".join(rows[0]) + " |")
        print("|" + "---|" * len(rows[0]))
        for r in rows:
            cells = (f"{v:.2f}" if isinstance(v, float) else str(v) for v in r.values())
            print("| " + " | ".join(cells) + " |")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
