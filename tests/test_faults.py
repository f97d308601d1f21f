"""Faults that lose nothing: a full disk (injected ENOSPC) or a file-size limit (RLIMIT_FSIZE -> EFBIG)
while a store, a label pass or a checkpoint is written gives one line, counts nothing complete, keeps
what was there and a rerun finishes; kill -9 while a checkpoint is written, then --resume, continues from
the previous checkpoint and ends like the uninterrupted run."""

from __future__ import annotations

import errno
import hashlib
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from synthetic_shards import make_shards

from selfodom_data.shards import ShardError, ShardStore, read_index, verify_shards

REPO = Path(__file__).resolve().parent.parent
DATA_CLI = [
    sys.executable,
    "-c",
    "import sys; from selfodom_data.cli import app; sys.argv[0] = 'selfodom-data'; app()",
]
TRAIN = """
import os, signal, sys
from selfodom_model.training import checkpoint as ck
kill_at = int(os.environ.get("KILL_AT_SAVE", "0"))  # kill -9 halfway through writing this checkpoint
full_at = int(os.environ.get("ENOSPC_AT_SAVE", "0"))  # the disk is full halfway through this checkpoint
if kill_at or full_at:
    import errno
    real_save, real_write, saves = ck.save_checkpoint, ck._File.write, []

    def half_then_fail(self, b):
        real_write(self, bytes(b)[: max(1, len(b) // 2)])
        self.flush()
        if kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def save(obj, path):
        saves.append(path)
        if len(saves) == (kill_at or full_at):
            ck._File.write = half_then_fail
        return real_save(obj, path)

    ck.save_checkpoint = save
from selfodom_model.train_cli import app
sys.argv[0] = "selfodom-train"
app()
"""


def env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), "SELFODOM_LOCK_WAIT": ""}


def limited(max_bytes: int):
    """preexec_fn: files of this process may not grow beyond ``max_bytes`` (writes fail with EFBIG)."""

    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (max_bytes, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    return apply


def run(cmd: list[str], max_bytes: int | None = None, **kw) -> subprocess.CompletedProcess:
    pre = limited(max_bytes) if max_bytes else None
    return subprocess.run(cmd, capture_output=True, text=True, env=env(), preexec_fn=pre, timeout=900, **kw)


def last_line(r: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in r.stderr + r.stdout, r.stderr[-3000:]
    return r.stderr.strip().splitlines()[-1]


def sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def hidden(root: Path) -> list[str]:
    return sorted(p.name for p in root.rglob(".*") if ".lock" != p.name)


# ------------------------------------------------------------------------------------------- stores
def test_injected_enospc_during_a_store_write(tmp_path, monkeypatch):
    from selfodom_data.shards import frame_files

    root = tmp_path / "sh"
    make_shards(root, {"a": "train"}, n_frames=8, height=16, width=24)
    before = {p.name: sha(p) for p in (root / "kitti" / "a.zarr").rglob("*") if p.is_file()}
    calls = []

    def full(self, s):
        calls.append(s)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(frame_files.FrameStreamWriter, "_flush", full)
    with pytest.raises(ShardError) as e:
        make_shards(root, {"b": "train"}, n_frames=70, height=16, width=24, seed=5)
    msg = str(e.value)
    assert calls and "\n" not in msg
    assert msg.startswith(
        f"{root / 'kitti' / 'b.zarr'}: cannot write image, lidar_depth (No space left on device"
    )
    assert msg.endswith("the store was not committed and its partial folder is removed; free space and rerun")
    assert not (root / "kitti" / "b.zarr").exists() and hidden(root) == []
    assert [e.sequence for e in read_index(root)] == ["a"]
    assert {p.name: sha(p) for p in (root / "kitti" / "a.zarr").rglob("*") if p.is_file()} == before
    monkeypatch.undo()
    make_shards(root, {"b": "train"}, n_frames=70, height=16, width=24, seed=5)  # the rerun finishes
    assert [e.sequence for e in read_index(root)] == ["a", "b"] and verify_shards(root).clean


@pytest.mark.slow
def test_efbig_during_a_build_then_the_rerun_finishes(kitti_raw_sample, tmp_path):
    root = tmp_path / "sh"
    make_shards(root, {"a": "train"}, n_frames=8, height=16, width=24)  # an earlier store: kept
    before = sha(root / "kitti" / "a.zarr" / "image" / "c" / "0" / "0" / "0" / "0")
    build = [*DATA_CLI, "build", "kitti", str(kitti_raw_sample), "--out", str(root)]
    build += ["--drive", "2011_09_26_drive_0052", "--width", "208", "--height", "64", "--no-progress"]
    r = run(build, max_bytes=100_000)  # the 20-frame image shard file is ~600 KB
    assert r.returncode == 1
    store = root / "kitti" / "2011_09_26_drive_0052.zarr"
    line = last_line(r)
    assert line.startswith(f"error: {store}: cannot write ") and "File too large (EFBIG)" in line, line
    assert not store.exists() and hidden(root) == []
    assert [e.sequence for e in read_index(root)] == ["a"]
    assert sha(root / "kitti" / "a.zarr" / "image" / "c" / "0" / "0" / "0" / "0") == before
    r = run(build)
    assert r.returncode == 0, r.stderr[-2000:]
    assert [e.sequence for e in read_index(root)] == ["2011_09_26_drive_0052", "a"]
    assert verify_shards(root).clean


@pytest.mark.slow
def test_efbig_during_a_label_pass_keeps_the_old_labels(tmp_path):
    from label_fixtures import Affine, save

    root = tmp_path / "sh"
    make_shards(root, {"a": "train"}, n_frames=70, height=64, width=96)  # labelled (synthetic truth)
    store = root / "kitti" / "a.zarr"
    old = {p.relative_to(store).as_posix(): sha(p) for p in (store / "labels").rglob("*") if p.is_file()}
    model = save(Affine(), tmp_path / "affine.ts")
    label = [*DATA_CLI, "label", str(root), "--depth-model", str(model), "--overwrite", "--no-progress"]
    label += ["--min-points", "10"]
    r = run(label, max_bytes=200_000)  # the 64-frame pseudo_depth shard file is ~1 MB
    assert r.returncode == 1
    line = last_line(r)
    assert line.startswith(f"error: {store / 'labels'}: cannot write the labels (File too large (EFBIG))"), (
        line
    )
    assert line.endswith("the store and its previous labels (if any) are intact; free space and relabel")
    assert ShardStore(store).label_attrs["model"] == "synthetic-truth" and hidden(root) == []
    assert {
        p.relative_to(store).as_posix(): sha(p) for p in (store / "labels").rglob("*") if p.is_file()
    } == old
    r = run(label)
    assert r.returncode == 0, r.stderr[-2000:]
    assert ShardStore(store).label_attrs["model_file"] == "affine.ts" and verify_shards(root).clean


def test_injected_enospc_during_a_label_pass_keeps_the_old_labels(tmp_path, monkeypatch):
    from label_fixtures import Affine, save
    from typer.testing import CliRunner
    from zarr.storage import _local

    from selfodom_data.cli import app

    root = tmp_path / "sh"
    make_shards(root, {"a": "train"}, n_frames=70, height=64, width=96)  # labelled (synthetic truth)
    store = root / "kitti" / "a.zarr"
    old = {p.relative_to(store).as_posix(): sha(p) for p in (store / "labels").rglob("*") if p.is_file()}
    model = save(Affine(), tmp_path / "affine.ts")
    label = ["label", str(root), "--depth-model", str(model), "--overwrite", "--no-progress"]
    label += ["--min-points", "10"]
    real, calls = _local._put, []

    def full(path, value, *a, **kw):  # zarr's local-store write: the disk fills at the first depth chunk
        if "pseudo_depth" in str(path) and "zarr.json" not in str(path):
            calls.append(path)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(path, value, *a, **kw)

    monkeypatch.setenv("SELFODOM_LOCK_WAIT", "")
    monkeypatch.setattr(_local, "_put", full)
    r = CliRunner().invoke(app, label)
    assert calls and r.exit_code == 1 and "Traceback" not in r.output, r.output
    line = r.output.strip().splitlines()[-1]
    want = f"error: {store / 'labels'}: cannot write the labels (No space left on device"
    assert line.startswith(want), line
    assert line.endswith("the store and its previous labels (if any) are intact; free space and relabel")
    assert ShardStore(store).label_attrs["model"] == "synthetic-truth" and hidden(root) == []
    assert {
        p.relative_to(store).as_posix(): sha(p) for p in (store / "labels").rglob("*") if p.is_file()
    } == old
    monkeypatch.setattr(_local, "_put", real)
    r = CliRunner().invoke(app, label)
    assert r.exit_code == 0, r.output[-2000:]
    assert ShardStore(store).label_attrs["model_file"] == "affine.ts" and verify_shards(root).clean


# -------------------------------------------------------------------------------------- checkpoints
@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("faults") / "shards"
    make_shards(root, {"s0": "train", "s1": "train"}, n_frames=8, height=64, width=64)
    return root


def train_cmd(shards: Path, run_dir: Path, epochs: int, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-c",
        TRAIN,
        str(shards),
        "--stage",
        "depth-pretrain",
        "--out",
        str(run_dir),
        "--window",
        "3",
        "--no-lstm",
        *extra,
        "height=64",
        "width=64",
        "epoch_size=4",
        "batch_size=2",
        f"epochs_depth_pretrain={epochs}",
        "progress=false",
        "threads=1",
        "workers=0",
        "export=false",
        "pose_hidden=16",
        "val_fraction=0",
        "tensorboard=false",
        "imagenet_weights=none",
    ]


def weights(ckpt: Path) -> dict[str, torch.Tensor]:
    c = torch.load(ckpt, map_location="cpu", weights_only=True)
    return {
        **{f"p.{k}": v for k, v in c["posenet"].items()},
        **{f"d.{k}": v for k, v in c["depthnet"].items()},
    }


@pytest.fixture(scope="module")
def straight(shards, tmp_path_factory) -> Path:
    """Two epochs of depth-pretrain (2 steps each), uninterrupted: the reference."""
    run_dir = tmp_path_factory.mktemp("straight") / "run"
    r = run(train_cmd(shards, run_dir, 2))
    assert r.returncode == 0, r.stderr[-3000:]
    return run_dir / "checkpoints" / "last.pt"


def same_as(straight: Path, ckpt: Path) -> None:
    a, b = torch.load(straight, weights_only=True), torch.load(ckpt, weights_only=True)
    assert (
        (b["step"], b["epoch"], b["stage"]) == (a["step"], a["epoch"], a["stage"]) == (4, 2, "depth-pretrain")
    )
    wa, wb = weights(straight), weights(ckpt)
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.mark.slow
def test_kill_9_while_a_checkpoint_is_written_then_resume(shards, straight, tmp_path):
    run_dir = tmp_path / "run"
    r = subprocess.run(
        train_cmd(shards, run_dir, 2), capture_output=True, text=True, env={**env(), "KILL_AT_SAVE": "2"}
    )
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    ckpts = run_dir / "checkpoints"
    partial = [p for p in ckpts.iterdir() if p.name.startswith(".last.pt.tmp-")]
    assert len(partial) == 1  # the half-written second checkpoint, never renamed into place
    assert torch.load(ckpts / "last.pt", weights_only=True)["step"] == 2  # the first one is intact
    r = run(train_cmd(shards, run_dir, 2, "--resume"))
    assert r.returncode == 0, r.stderr[-3000:]
    assert not partial[0].exists()  # removed by the resumed run
    same_as(straight, ckpts / "last.pt")


@pytest.mark.slow
def test_efbig_while_a_checkpoint_is_written_then_resume(shards, straight, tmp_path):
    run_dir = tmp_path / "run"
    r = run(train_cmd(shards, run_dir, 1))  # epoch 1: the checkpoint that must survive
    assert r.returncode == 0, r.stderr[-3000:]
    last = run_dir / "checkpoints" / "last.pt"
    before, names = sha(last), sorted(p.name for p in last.parent.iterdir())
    limit = last.stat().st_size // 2  # everything else the run writes is far smaller
    r = run(train_cmd(shards, run_dir, 2, "--resume"), max_bytes=limit)
    assert r.returncode == 1
    line = last_line(r)
    assert line == (
        f"error: {last}: cannot write the checkpoint (File too large (EFBIG)); the previous checkpoint is "
        "intact: free space and rerun with --resume"
    )
    assert sha(last) == before and sorted(p.name for p in last.parent.iterdir()) == names  # no temporary
    r = run(train_cmd(shards, run_dir, 2, "--resume"))
    assert r.returncode == 0, r.stderr[-3000:]
    same_as(straight, last)


@pytest.mark.slow
def test_enospc_while_a_checkpoint_is_written_then_resume(shards, straight, tmp_path):
    """The disk fills halfway through the second checkpoint: one line, the first checkpoint intact, no
    temporary left, and --resume ends like the uninterrupted run."""
    run_dir = tmp_path / "run"
    r = subprocess.run(
        train_cmd(shards, run_dir, 2), capture_output=True, text=True, env={**env(), "ENOSPC_AT_SAVE": "2"}
    )
    assert r.returncode == 1
    last = run_dir / "checkpoints" / "last.pt"
    assert last_line(r) == (
        f"error: {last}: cannot write the checkpoint (No space left on device (ENOSPC)); the previous "
        "checkpoint is intact: free space and rerun with --resume"
    )
    assert torch.load(last, weights_only=True)["step"] == 2  # the first checkpoint
    assert not [p for p in last.parent.iterdir() if p.name.startswith(".")]  # no temporary left
    r = run(train_cmd(shards, run_dir, 2, "--resume"))
    assert r.returncode == 0, r.stderr[-3000:]
    same_as(straight, last)
