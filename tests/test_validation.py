"""Validation without the test set: held-out windows of the training split, per-epoch diagnostics
(translation ratio, depth ratio, valid fractions, loss), best.pt, the fine-drift warning, TensorBoard."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from synthetic_shards import make_shards

from selfodom_data.shards import ShardError, ShardStore
from selfodom_model.training import Config, WindowDataset, train
from selfodom_model.training.data import split_windows

H, W = 64, 96


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("val") / "shards"
    make_shards(root, {"a": "train", "b": "train", "t": "test"}, n_frames=10, height=H, width=W)
    return root


def tiny(shards: Path, out: Path, **kw) -> Config:
    base = dict(
        shards=str(shards),
        out=str(out),
        window=3,
        batch_size=2,
        epoch_size=4,
        workers=0,
        pose_hidden=16,
        epochs_coarse=1,
        epochs_fine=1,
        epochs_depth_pretrain=1,
        log_every=1,
        progress=False,
        export=False,
        threads=1,
        val_windows=4,
    )
    base.update(kw)
    return Config(**base)


def records(run: Path, event: str) -> list[dict]:
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    return [r for r in lines if r["event"] == event]


def test_split_windows_never_share_a_frame():
    starts = np.arange(8)  # 10 frames, windows of 3
    tr, va = split_windows(starts, 3, 10, 0.3, "train"), split_windows(starts, 3, 10, 0.3, "val")
    assert tr.tolist() == [0, 1, 2, 3, 4] and va.tolist() == [7]  # cut = 7
    assert max(tr) + 3 - 1 < min(va)


def test_val_parts_of_the_split(shards):
    kw = dict(split="train", n=3, use_imu=True, size=(H, W))
    allw = WindowDataset(shards, **kw)
    tr = WindowDataset(shards, part="train", val_sequences=["b"], val_fraction=0.3, **kw)
    va = WindowDataset(shards, part="val", val_sequences=["b"], val_fraction=0.3, **kw)
    seq = lambda ds: [(ds.meta[int(si)].sequence, int(s)) for si, s in ds.items]  # noqa: E731
    assert seq(tr) == [("a", s) for s in range(5)]  # b held out whole; a's windows end before frame 7
    assert seq(va) == [("a", 7)] + [("b", s) for s in range(8)]
    assert len(allw) == 16 and not set(seq(tr)) & set(seq(va))
    with pytest.raises(ShardError, match=r"val_sequences \['t'\] are not sequences of split 'train'"):
        WindowDataset(shards, part="train", val_sequences=["t"], **kw)


def test_training_never_opens_the_test_split_and_writes_diagnostics(shards, tmp_path, monkeypatch):
    opened: list[Path] = []
    orig = ShardStore.__init__

    def record(self, path):
        opened.append(Path(path))
        orig(self, path)

    monkeypatch.setattr(ShardStore, "__init__", record)
    run = tmp_path / "run"
    res = train(tiny(shards, run, stage="depth-pretrain", val_fraction=0.3, epochs_depth_pretrain=2))
    assert opened and not [p for p in opened if p.name == "t.zarr"]  # the test store: never opened
    vals = records(run, "val")
    assert len(vals) == 2 and all(v["held_out"] for v in vals)
    for v in vals:
        assert {"ratio", "ratio_p10", "ratio_p90", "depth_ratio", "loss", "valid_fwd", "valid_bwd"} <= set(v)
        assert v["windows"] == 2 and 0 < v["valid_fwd"] <= 1 and v["depth_ratio"] > 0
    assert (run / "checkpoints" / "best.pt").is_file()
    assert "val_ratio" in res.summary["depth-pretrain"] and "valid_bwd" in res.summary["depth-pretrain"]


def test_fine_drift_from_coarse_warns(shards, tmp_path, caplog):
    run = tmp_path / "drift"
    train(tiny(shards, run, stage="all", val_sequences=["b"], fine_drift_warn=0.0, diag_every=1))
    val = records(run, "val")
    assert {v["stage"] for v in val} == {"coarse", "fine"}
    warn = [w for w in records(run, "warning") if "losing the metric scale" in w["message"]]
    assert warn and "from the coarse stage" in warn[0]["message"]  # (the other: the warm-up covers fine)
    assert "losing the metric scale" in caplog.text


def test_no_train_stores_says_which_splits_exist(tmp_path):
    root = tmp_path / "s"
    make_shards(root, {"x": "unassigned"}, n_frames=4, height=H, width=W)
    with pytest.raises(ShardError) as e:
        WindowDataset(root, split="train", n=3)
    msg = str(e.value)
    assert "no shard stores for split 'train'" in msg and "unassigned (1 sequence)" in msg
    assert "split=unassigned" in msg


def test_tensorboard_event_file_has_every_term_and_images(shards, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "tb"
    train(tiny(shards, run, stage="depth-pretrain", val_fraction=0.3, image_every=1, tensorboard=True))
    (ev,) = (run / "tb").glob("events.out.tfevents.*")
    acc = EventAccumulator(str(ev), size_guidance={"images": 0, "scalars": 0})
    acc.Reload()
    scalars = set(acc.Tags()["scalars"])
    for k in (
        "loss",
        "fwd",
        "bwd",
        "pho",
        "gc",
        "smooth",
        "valid",
        "valid_bwd",
        "ratio",
        "lr",
        "windows_per_s",
    ):
        assert f"depth-pretrain/{k}" in scalars, k
    for k in ("ratio", "depth_ratio", "loss", "valid_fwd", "valid_bwd"):
        assert f"depth-pretrain/val_{k}" in scalars, k
    assert {"depth-pretrain/depth", "depth-pretrain/target", "depth-pretrain/warped"} <= set(
        acc.Tags()["images"]
    )
    loss = acc.Scalars("depth-pretrain/loss")
    jl = [r for r in records(run, "step")]
    assert [s.step for s in loss] == [r["step"] for r in jl]
    np.testing.assert_allclose([s.value for s in loss], [r["loss"] for r in jl], rtol=1e-6)


def test_trainer_refuses_split_leakage_unless_allowed(tmp_path):
    from selfodom_data.shards import LeakageError

    root = tmp_path / "leak"
    make_shards(
        root, {"a": "train", "t": "test"}, n_frames=8, height=H, width=W, raw_drive="2011_09_30_drive_0033"
    )
    run = tmp_path / "run"
    with pytest.raises(LeakageError, match=r"train store kitti/a .* inside test store kitti/t"):
        train(tiny(root, run, stage="depth-pretrain"))
    assert not run.exists()  # refused before anything is written
    train(tiny(root, run, stage="depth-pretrain", allow_leakage=True, epochs_depth_pretrain=0))
    (rec,) = records(run, "leakage")
    assert rec["allowed"] and "raw frames 0..7 of 2011_09_30_drive_0033" in rec["overlaps"][0]


def test_trainer_uses_the_manifest_test_ranges_recorded_by_build_and_label(tmp_path, caplog):
    """A training store of odometry 09's drive with no test store in the root: refused through the test
    ranges that build and label record in SHARDS/split_ranges.json (the trainer reads no manifest)."""
    from selfodom_data.manifest import load_manifest
    from selfodom_data.shards import LeakageError, read_split_ranges, write_split_ranges

    root = tmp_path / "leak"
    make_shards(root, {"a": "train"}, n_frames=8, height=H, width=W, raw_drive="2011_09_30_drive_0033")
    run = tmp_path / "run"
    # no recorded ranges (stores written by hand or by an older toolkit): trains, with a warning naming why
    with caplog.at_level("WARNING"):
        train(tiny(root, tmp_path / "unchecked", stage="depth-pretrain", epochs_depth_pretrain=0))
    assert any("split_ranges.json" in r.getMessage() for r in caplog.records)
    mf = load_manifest()
    write_split_ranges(root, mf.split_ranges())
    got = read_split_ranges(root)
    assert got is not None and {(u.label, u.split, u.source, u.start, u.end) for u in got} == {
        (u.label, u.split, u.source, u.start, u.end) for u in mf.split_ranges()
    }
    with pytest.raises(
        LeakageError,
        match=r"train store kitti/a .* uses raw frames 0\.\.7 of 2011_09_30_drive_0033 \(8 frames\) inside "
        r"test sequence kitti/09 \(data_manifest\.yaml kitti\.sequences\.09\) \(frames 0\.\.1590\)",
    ):
        train(tiny(root, run, stage="depth-pretrain"))
    assert not run.exists()  # refused before anything is written
    train(tiny(root, run, stage="depth-pretrain", allow_leakage=True, epochs_depth_pretrain=0))
    (rec,) = records(run, "leakage")
    assert "inside test sequence kitti/09" in rec["overlaps"][0]
