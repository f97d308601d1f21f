"""``selfodom-data verify`` and the per-chunk checksum of shard format 3: a flipped byte in any chunk is
reported by verify (store, array, frame) and by the loader (one line naming store and frame); tampered
metadata, a stale index and missing files are reported with the command that repairs them; format-2
stores (no chunk checksum) still verify what they can."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import zarr
from synthetic_shards import make_shards
from typer.testing import CliRunner
from zarr.codecs import ZstdCodec

from selfodom_data.cli import app
from selfodom_data.shards import CorruptChunkError, ShardStore, verify_shards
from selfodom_data.shards.frame_files import EMPTY, frame_layout, parse_index

N = 70  # two shard files per per-frame array (64 + 6 frames)
PIPELINES = ["zarr.core.codec_pipeline.BatchedCodecPipeline"]
try:
    import zarrs  # noqa: F401

    PIPELINES.append("zarrs.ZarrsCodecPipeline")
except ImportError:
    pass


@pytest.fixture(scope="module")
def clean_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("verify") / "sh"
    make_shards(root, {"a": "train", "b": "test"}, n_frames=N, height=40, width=48)  # trainable: >= 33 px
    return root


def copy(clean_root: Path, to: Path) -> Path:
    import shutil

    return Path(shutil.copytree(clean_root, to / "sh"))


def flip(path: Path, pos: int) -> None:
    raw = bytearray(path.read_bytes())
    raw[pos] ^= 0x10
    path.write_bytes(bytes(raw))


def chunk_spans(store: Path, name: str) -> list[tuple[int, Path, int, int]]:
    """(frame, shard file, offset, length) of every stored chunk of a per-frame array."""
    a = zarr.open_array(store / name, mode="r")
    lay = frame_layout(a, store / name)
    out = []
    for s in range(-(-lay.shape[0] // lay.frames_per_shard)):
        f = lay.shard_file(s)
        index = parse_index(f.read_bytes(), lay, s)
        for i, (off, nb) in enumerate(index[: lay.frames_in(s)]):
            if off != EMPTY:
                out.append((s * lay.frames_per_shard + i, f, int(off), int(nb)))
    return out


def test_clean_root_is_clean_and_cli_exits_0(clean_root):
    res = verify_shards(clean_root)
    assert res.clean and res.stores == ["kitti/a", "kitti/b"] and res.notes == []
    # every chunk: 3 per-frame arrays x 70 frames, 9 small arrays, lidar_returns and 2 small label arrays
    assert res.chunks == res.checksummed == 2 * (3 * N + 12)
    quick = verify_shards(clean_root, quick=True, sample=3)
    assert quick.clean and quick.chunks == 2 * (3 * 5 + 12)
    r = CliRunner().invoke(app, ["verify", str(clean_root), "--no-progress"])
    assert r.exit_code == 0 and r.output.strip().endswith("clean"), r.output
    assert CliRunner().invoke(app, ["verify", str(clean_root / "nope")]).exit_code == 2


def test_a_flipped_byte_in_any_chunk_is_reported_by_verify_and_the_loader(clean_root, tmp_path):
    root = copy(clean_root, tmp_path)
    store = root / "kitti" / "a.zarr"
    rng = np.random.default_rng(0)
    flipped = []
    for name in ("image", "lidar_depth", "labels/pseudo_depth"):  # one byte in every chunk at once
        for k, f, off, nb in chunk_spans(store, name):
            flip(f, off + int(rng.integers(0, nb)))  # anywhere in the chunk, its crc32c included
            flipped.append((name, k))
    res = verify_shards(root)
    got = [(p.array, int(p.frames)) for p in res.problems]
    assert sorted(got) == sorted(flipped) and {p.store for p in res.problems} == {"kitti/a"}
    assert all("checksum mismatch" in p.what and p.repair.startswith("selfodom-data ") for p in res.problems)
    st = ShardStore(store)
    for name, k in flipped:
        with pytest.raises(CorruptChunkError) as e:
            st.frames(name, k, k + 1)
        msg = str(e.value)
        assert "\n" not in msg and msg.startswith(f"{store}: {name} frame {k}: chunk checksum mismatch")
    # the small arrays: zarr's crc32c codec, reported by verify and by the loader's window reads
    root = copy(clean_root, tmp_path / "again")
    store = root / "kitti" / "a.zarr"
    small = ("timestamp", "pose", "imu", "labels/eps")
    for name in small:
        f = next(p for p in (store / name / "c").rglob("*") if p.is_file())
        raw = f.read_bytes()
        flip(f, len(raw) // 2)
        res = verify_shards(root)
        assert ("kitti/a", name) in {(p.store, p.array) for p in res.problems}, res.problems
        for pipeline in PIPELINES:  # zarrs checks no crc32c of a chunk it decodes in part: read whole
            with (
                zarr.config.set({"codec_pipeline.path": pipeline}),
                pytest.raises(
                    CorruptChunkError, match=rf"^{store}: {name} frames 0\.\.[34]: chunk checksum mismatch"
                ),
            ):
                ShardStore(store).window(0, 5, with_labels=True)
        f.write_bytes(raw)
    print(f"flipped bytes: {len(flipped)} per-frame chunks and {len(small)} small arrays, all reported")
    assert len(flipped) == 3 * N


def test_the_trainer_stops_with_one_line_naming_store_and_frame(clean_root, tmp_path):
    root = copy(clean_root, tmp_path)
    store = root / "kitti" / "a.zarr"
    for _k, f, off, nb in chunk_spans(store, "image"):
        flip(f, off + nb // 2)  # every image chunk of store a
    run = tmp_path / "run"
    args = [str(root), "--stage", "depth-pretrain", "--out", str(run), "--window", "3", "--no-lstm"]
    args += ["height=40", "width=48", "epoch_size=4", "batch_size=2", "progress=false", "threads=1"]
    args += ["pose_hidden=8", "export=false", "imagenet_weights=none"]
    from selfodom_model.train_cli import app as train_app

    for workers in (0, 1):
        r = CliRunner().invoke(train_app, [*args, f"workers={workers}"])
        assert r.exit_code == 1, r.output
        line = r.output.strip().splitlines()[-1]
        assert line.startswith(f"error: {store}: image frame ") and "chunk checksum mismatch" in line, (
            r.output
        )


def test_tampered_metadata_stale_index_and_missing_files(clean_root, tmp_path):
    root = copy(clean_root, tmp_path)
    a, b = root / "kitti" / "a.zarr", root / "kitti" / "b.zarr"
    meta = json.loads((a / "pose" / "zarr.json").read_text())
    meta["data_type"] = "float32"
    (a / "pose" / "zarr.json").write_text(json.dumps(meta))
    next((a / "lidar_depth" / "c").rglob("0/0/0")).unlink()  # frames 0..63 read as zeros
    idx = json.loads((root / "index.json").read_text())
    idx["sequences"][1]["frames"] = 3
    (root / "index.json").write_text(json.dumps(idx))
    (root / "kitti" / ".c.zarr.partial-123").mkdir()
    import shutil

    shutil.rmtree(b / "labels" / "eps_valid")
    res = verify_shards(root)
    got = {(p.store, p.array, p.frames): p for p in res.problems}
    assert set(got) == {
        ("kitti/a", "pose", ""),
        ("kitti/a", "lidar_depth", "0..63"),
        ("index.json", "", ""),
        ("kitti/b", "labels/eps_valid", ""),
    }, res.problems
    assert got[("kitti/a", "pose", "")].what == "dtype float32, the format says float64"
    assert got[("kitti/a", "pose", "")].repair == (
        f"selfodom-data build kitti RAW --out {root} --drive a --split train --overwrite (then relabel)"
    )
    assert got[("index.json", "", "")].what == "kitti/b: frames=3, the store has 70"
    assert "rebuild_index" in got[("index.json", "", "")].repair
    assert got[("kitti/b", "labels/eps_valid", "")].repair.startswith(
        f"selfodom-data label {root} --sequence b"
    )
    assert any(".c.zarr.partial-123" in n for n in res.notes)
    r = CliRunner().invoke(app, ["verify", str(root), "--no-progress", "--json", str(tmp_path / "v.json")])
    assert r.exit_code == 1 and "4 problems" in r.output and "dtype float32" in r.output
    assert json.loads((tmp_path / "v.json").read_text())["clean"] is False


def test_format_2_stores_verify_what_they_can(tmp_path, monkeypatch):
    from selfodom_data.shards import schema, writer

    monkeypatch.setattr(schema, "compressors", lambda *a: (schema.compressor(*a),))
    monkeypatch.setattr(writer, "FORMAT_VERSION", 2)
    make_shards(tmp_path / "v2", {"a": "train"}, n_frames=12, height=8, width=12)
    monkeypatch.undo()
    root = tmp_path / "v2"
    res = verify_shards(root)
    assert res.clean and res.checksummed == 0 and res.chunks > 0
    assert res.notes == [
        "kitti/a: format 2 has no chunk checksums: its chunks were decoded, not checksummed (damage that "
        "still decodes is caught only by the value checks)"
    ]
    store = root / "kitti" / "a.zarr"
    spans = chunk_spans(store, "lidar_depth")
    found = {"header": 0, "middle": 0}
    for where in found:
        for k, f, off, nb in spans:
            raw = f.read_bytes()
            flip(f, off if where == "header" else off + nb // 2)
            res = verify_shards(root)
            found[where] += any(p.array == "lidar_depth" and p.frames == str(k) for p in res.problems)
            f.write_bytes(raw)
    print(f"format 2, flipped LIDAR chunks found without a checksum: {found} of {len(spans)} each")
    assert found["header"] == len(spans)  # a broken zstd frame does not decode: reported
    assert verify_shards(root).clean


def test_format_1_zstd_stores_read_and_verify(tmp_path, monkeypatch):
    from selfodom_data.shards import schema, writer

    monkeypatch.setattr(schema, "compressors", lambda *a: (ZstdCodec(level=3),))
    monkeypatch.setattr(writer, "FORMAT_VERSION", 1)
    make_shards(tmp_path / "v1", {"a": "train"}, n_frames=6, height=8, width=12)
    monkeypatch.undo()
    res = verify_shards(tmp_path / "v1")
    assert res.clean and "format 1 has no chunk checksums" in res.notes[0]
