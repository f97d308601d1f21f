"""The direct shard-file writer and reader (``selfodom_data.shards.frame_files``) against zarr itself."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import zarr
from synthetic_shards import make_shards
from zarr.codecs import ZstdCodec

from selfodom_data.shards import ShardError, ShardStore
from selfodom_data.shards.frame_files import FrameReader, FrameStreamWriter, frame_layout
from selfodom_data.shards.schema import WRITE_PIPELINE, chunking, create_array


def _frames(name: str, n: int, h: int = 12, w: int = 20) -> np.ndarray:
    rng = np.random.default_rng(1)
    if name == "image":
        x = rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8)
        x[..., 1] //= 4  # some structure for the shuffle filters
    elif name == "lidar_depth":
        x = np.where(rng.random((n, h, w)) < 0.1, rng.uniform(1, 80, (n, h, w)), 0).astype(np.float32)
    else:
        x = rng.uniform(2.0, 60.0, (n, h, w)).astype(np.float32)
    x[3] = 0  # a frame equal to the fill value is not stored
    return x


def _files(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.mark.parametrize("name", ["image", "lidar_depth", "pseudo_depth"])
@pytest.mark.parametrize("n", [70, 64, 5, 130])
def test_stream_writer_writes_zarrs_bytes(tmp_path, name, n):
    data = _frames(name, n)
    data[n - 1] = 0 if n > 64 else data[n - 1]  # also a trailing empty frame
    a = create_array(zarr.open_group(tmp_path / "zarr", mode="w"), name, data.shape, str(data.dtype))
    with zarr.config.set({"codec_pipeline.path": WRITE_PIPELINE}):
        a[...] = data
    b = create_array(zarr.open_group(tmp_path / "mine", mode="w"), name, data.shape, str(data.dtype))
    lay = frame_layout(b, tmp_path / "mine" / name)
    assert lay is not None
    w = FrameStreamWriter(lay)
    order = np.random.default_rng(0).permutation(n)  # any arrival order
    for k in order:
        w.put(int(k), data[k])
    w.put(1, data[1] + 1)  # a frame put twice: the last one wins
    w.put(1, data[1])
    w.close()
    assert _files(tmp_path / "mine") == _files(tmp_path / "zarr")
    back = zarr.open_array(tmp_path / "mine" / name, mode="r")[...]
    assert np.array_equal(back, data)


def test_stream_writer_rewrites_a_flushed_shard(tmp_path):
    data = _frames("pseudo_depth", 10)
    b = create_array(zarr.open_group(tmp_path / "g", mode="w"), "pseudo_depth", data.shape, "float32")
    w = FrameStreamWriter(frame_layout(b, tmp_path / "g" / "pseudo_depth"))
    for k in range(10):
        w.put(k, data[k])  # the shard is complete and written here
    new = data[4] * 2
    w.put(4, new)
    w.close()
    want = data.copy()
    want[4] = new
    assert np.array_equal(zarr.open_array(tmp_path / "g" / "pseudo_depth")[...], want)


@pytest.mark.parametrize("codec", ["format", "v1-zstd3"])
def test_frame_reader_equals_zarr(tmp_path, codec):
    data = _frames("image", 140)
    g = zarr.open_group(tmp_path / "g", mode="w")
    if codec == "format":
        a = create_array(g, "image", data.shape, "uint8")
    else:  # format v1 stores: zstd level 3 everywhere, the same layout
        a = g.create_array(
            name="image",
            shape=data.shape,
            dtype="uint8",
            compressors=ZstdCodec(level=3),
            fill_value=0,
            **chunking("image", data.shape),
        )
    a[:130] = data[:130]  # the last frames never written: fill value
    lay = frame_layout(a, tmp_path / "g" / "image")
    assert lay is not None
    r = FrameReader(lay)
    want = zarr.open_array(tmp_path / "g" / "image", mode="r")[...]
    for s, e in [(0, 5), (60, 67), (125, 140), (3, 4), (0, 140), (138, 200)]:
        assert np.array_equal(r.read(s, e), want[s:e])


def test_frame_layout_refuses_other_layouts(tmp_path):
    g = zarr.open_group(tmp_path / "g", mode="w")
    a = g.create_array(name="x", shape=(10, 4, 4), dtype="float32", chunks=(2, 4, 4), fill_value=0)
    assert frame_layout(a, tmp_path / "g" / "x") is None  # no sharding, 2 frames per chunk
    b = g.create_array(
        name="y", shape=(10, 4, 4), dtype="float32", chunks=(1, 4, 4), shards=(5, 4, 4), fill_value=1
    )
    assert frame_layout(b, tmp_path / "g" / "y") is None  # fill value 1


def test_corrupt_shard_index_names_the_file(tmp_path):
    data = _frames("lidar_depth", 8)
    a = create_array(zarr.open_group(tmp_path / "g", mode="w"), "lidar_depth", data.shape, "float32")
    a[...] = data
    f = tmp_path / "g" / "lidar_depth" / "c" / "0" / "0" / "0"
    raw = bytearray(f.read_bytes())
    raw[-10] ^= 0xFF
    f.write_bytes(bytes(raw))
    with pytest.raises(
        ShardError, match=r"lidar_depth frames 0\.\.7: shard index checksum mismatch in lidar_depth/c/0/0/0"
    ):
        FrameReader(frame_layout(a, tmp_path / "g" / "lidar_depth")).read(0, 3)


def test_store_frames_takes_the_direct_path(tmp_path):
    make_shards(tmp_path, {"s0": "train"}, n_frames=12, height=8, width=16)
    st = ShardStore(next(tmp_path.glob("*/*.zarr")))
    assert int(st.attrs["format_version"]) == 3
    for name in ("image", "lidar_depth", "labels/pseudo_depth"):
        assert st._readers.get(name) is None
        assert np.array_equal(st.frames(name, 2, 9), st.array(name)[2:9])
        assert st._readers[name] is not None  # the direct path was taken


def test_format_1_stores_still_read_the_same(tmp_path, monkeypatch):
    """A store as toolkit 0.1 wrote it (zstd 3 everywhere, format_version 1, no stored statistics) gives
    the trainer the same samples as the format-2 store of the same data."""
    import shutil

    import torch

    from selfodom_data.shards import schema, writer
    from selfodom_model.training.data import WindowDataset

    make_shards(tmp_path / "v2", {"s0": "train"}, n_frames=9, height=8, width=16)
    monkeypatch.setattr(schema, "compressors", lambda *a: (ZstdCodec(level=3),))
    monkeypatch.setattr(writer, "FORMAT_VERSION", 1)
    make_shards(tmp_path / "v1", {"s0": "train"}, n_frames=9, height=8, width=16)
    monkeypatch.undo()
    old = next((tmp_path / "v1").glob("*/*.zarr"))
    shutil.rmtree(old / "lidar_returns")
    meta = zarr.open_array(old / "image").metadata.to_dict()
    assert meta["codecs"][0]["configuration"]["codecs"][1]["name"] == "zstd"
    assert ShardStore(old).attrs["format_version"] == 1
    a = WindowDataset(tmp_path / "v1", n=3, with_labels=True, with_lidar=True)
    b = WindowDataset(tmp_path / "v2", n=3, with_labels=True, with_lidar=True)
    for i in range(len(a)):
        x, y = a[i], b[i]
        assert all(torch.equal(x[k], y[k]) for k in x if k != "store")


def test_stream_writer_from_several_threads(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    data = _frames("image", 150)
    a = create_array(zarr.open_group(tmp_path / "zarr", mode="w"), "image", data.shape, "uint8")
    with zarr.config.set({"codec_pipeline.path": WRITE_PIPELINE}):
        a[...] = data
    b = create_array(zarr.open_group(tmp_path / "mine", mode="w"), "image", data.shape, "uint8")
    w = FrameStreamWriter(frame_layout(b, tmp_path / "mine" / "image"))
    with ThreadPoolExecutor(4) as pool:
        list(pool.map(lambda k: w.put(k, data[k]), [*range(150), *range(60, 70)]))  # some twice
    w.close()
    assert _files(tmp_path / "mine") == _files(tmp_path / "zarr")
