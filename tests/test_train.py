"""Trainer: stages run and reduce their loss, refuse without labels, resume reproduces the straight run
bit-for-bit, checkpoints load weights-only, load_posenet, CLI defaults."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_shards import make_shards
from typer.testing import CliRunner

from selfodom_model.training import (
    Config,
    LabelsMissingError,
    TrainError,
    TrainingInterrupted,
    WindowDataset,
    build_depthnet,
    build_posenet,
    load_posenet,
    stage_loss,
    train,
)
from selfodom_model.training import checkpoint as ck

H, W = 64, 64


def tiny(shards: Path, out: Path, **kw) -> Config:
    base = dict(
        shards=str(shards),
        out=str(out),
        window=3,
        batch_size=2,
        epoch_size=4,
        workers=0,
        pose_hidden=32,
        epochs_coarse=1,
        epochs_fine=2,
        epochs_depth_pretrain=1,
        log_every=1,
        progress=False,
        export=False,
        threads=1,
    )
    base.update(kw)
    return Config(**base)


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("train") / "shards"
    make_shards(root, {"s0": "train", "s1": "train", "t0": "test"}, n_frames=8, height=H, width=W)
    return root


@pytest.fixture(scope="module")
def unlabelled(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("nolabels") / "shards"
    make_shards(root, {"s0": "train"}, n_frames=6, height=H, width=W, labels=None)
    return root


@pytest.fixture(scope="module")
def straight(shards, tmp_path_factory):
    """coarse 1 epoch + fine 2 epochs (2 steps each), uninterrupted."""
    out = tmp_path_factory.mktemp("runs") / "straight"
    res = train(tiny(shards, out, stage="all"))
    return res


def _weights(ckpt_path: Path) -> dict[str, torch.Tensor]:
    c = torch.load(ckpt_path, map_location="cpu", weights_only=True)
    return {f"p.{k}": v for k, v in c["posenet"].items()} | {f"d.{k}": v for k, v in c["depthnet"].items()}


def _assert_same(a: Path, b: Path) -> None:
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys()
    diff = max(float((wa[k].double() - wb[k].double()).abs().max()) for k in wa)
    assert diff == 0.0, f"weights differ by {diff}"
    ca = torch.load(a, map_location="cpu", weights_only=True)
    cb = torch.load(b, map_location="cpu", weights_only=True)
    assert ca["step"] == cb["step"] and ca["stage"] == cb["stage"] and ca["epoch"] == cb["epoch"]


@pytest.mark.slow
def test_straight_run_files(straight, shards):
    run = straight.run_dir
    c = torch.load(run / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)
    for k in ("posenet", "depthnet", "optimizer", "config", "stage", "epoch", "step", "rng"):
        assert k in c
    assert (c["stage"], c["epoch"], c["step"]) == ("fine", 2, 6) and c["stages_done"] == ["coarse", "fine"]
    assert (run / "config.yaml").is_file()
    lines = (run / "metrics.jsonl").read_text().splitlines()
    import json

    recs = [json.loads(x) for x in lines]
    steps = [r for r in recs if r["event"] == "step"]
    assert [r["step"] for r in steps] == [1, 2, 3, 4, 5, 6]
    assert {r["stage"] for r in steps} == {"coarse", "fine"}
    assert all(np.isfinite(r["loss"]) and r["windows_per_s"] > 0 and "ratio" in r for r in steps)
    assert "smooth" in steps[-1] and "smooth" not in steps[0]  # refine vs forward loss
    assert not list((run / "checkpoints").glob(".*tmp*"))  # atomic writes leave no temporaries


@pytest.mark.slow
def test_resume_mid_epoch_is_bit_exact(straight, shards, tmp_path):
    """SIGINT during fine epoch 1 -> checkpoint -> --resume == the uninterrupted run."""
    out = tmp_path / "interrupted"

    def hit(step: int) -> None:
        if step == 5:  # first batch of the second fine epoch (coarse: steps 1-2, fine: 3-4, 5-6)
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingInterrupted) as ei:
        train(tiny(shards, out, stage="all"), on_step=hit)
    c = torch.load(ei.value.checkpoint, map_location="cpu", weights_only=True)
    assert (c["stage"], c["epoch"], c["batch_in_epoch"], c["step"]) == ("fine", 1, 1, 5)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handler restored
    res = train(tiny(shards, out, stage="all", resume=True))
    _assert_same(straight.run_dir / "checkpoints" / "last.pt", res.checkpoint)


@pytest.mark.slow
def test_resume_after_epoch_with_more_epochs(straight, shards, tmp_path):
    """1 fine epoch, then resume with epochs_fine=2 == 2 fine epochs straight."""
    out = tmp_path / "short"
    first = train(tiny(shards, out, stage="all", epochs_fine=1))
    c = torch.load(first.checkpoint, map_location="cpu", weights_only=True)
    assert c["stages_done"] == ["coarse", "fine"] and c["step"] == 4
    res = train(tiny(shards, out, stage="all", epochs_fine=2, resume=True))
    _assert_same(straight.run_dir / "checkpoints" / "last.pt", res.checkpoint)


def test_each_stage_loss_falls_on_a_fixed_batch(shards):
    cfg = tiny(shards, Path("unused"), lr_fine=1e-4)
    torch.manual_seed(0)
    ds = WindowDataset(shards, n=3, with_labels=True, with_lidar=True)  # the fine stage's depth anchor
    batch = {k: torch.stack([ds[i][k] for i in (0, 3)]) for k in ds[0]}
    for stage in ("coarse", "fine", "depth-pretrain"):
        pose, depth = build_posenet(cfg), build_depthnet(cfg)
        params = list(pose.parameters()) + ([] if stage == "coarse" else list(depth.parameters()))
        opt = torch.optim.Adam(params, lr=cfg.lr(stage) if stage != "fine" else 1e-4)
        losses = []
        for _ in range(6):
            L, terms = stage_loss(stage, batch, pose, None if stage == "coarse" else depth, cfg)
            opt.zero_grad()
            L["total"].backward()
            opt.step()
            losses.append(float(L["total"].detach()))
        assert losses[-1] < losses[0], (stage, losses)
        if stage == "coarse":
            assert set(terms) >= {"pho", "gc"} and "smooth" not in terms
        else:
            assert set(terms) >= {"fwd", "bwd", "smooth"}


def test_refuses_without_labels(unlabelled, tmp_path):
    out = tmp_path / "run"
    with pytest.raises(LabelsMissingError, match=r"selfodom-data label .* --depth-model RUN/export/depth.ts"):
        train(tiny(unlabelled, out, stage="coarse"))
    assert not out.exists()  # nothing written
    with pytest.raises(LabelsMissingError):
        train(tiny(unlabelled, out, stage="all"))


def test_cli_default_stops_without_labels(unlabelled, tmp_path, monkeypatch):
    from selfodom_model.train_cli import app

    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, [str(unlabelled)])
    assert r.exit_code == 1, r.output
    assert "kitti_vio.yaml" in r.output  # VIO shards -> the KITTI VIO config
    assert "selfodom-data label" in r.output and "pseudo depth labels" in r.output
    assert not (tmp_path / "runs").exists()
    r = CliRunner().invoke(app, [str(unlabelled), "--resume"])
    assert r.exit_code == 1 and "--resume needs --out" in r.output
    r = CliRunner().invoke(app, [str(unlabelled), "bogus_key=1"])
    assert r.exit_code == 1 and "unknown config option 'bogus_key'" in r.output


@pytest.mark.slow
def test_load_posenet_and_foreign_weights(straight, shards, tmp_path):
    net, cfg = load_posenet(straight.run_dir, checkpoint="last")  # the final network (default: best.pt)
    assert cfg.window == 3 and (cfg.height, cfg.width) == (H, W) and cfg.use_imu and cfg.pose_hidden == 32
    ref = straight.posenet.state_dict()
    for k, v in net.state_dict().items():
        assert torch.equal(v.cpu(), ref[k].cpu()), k
    assert not net.training
    # imu standardisation was fitted on the train split and travels with the weights
    assert not torch.allclose(net.imu_std, torch.tensor([9.81] * 3 + [1.0] * 3))
    # a plain (foreign) state dict: options inferred from the keys, weights-only
    plain = tmp_path / "plain.pt"
    torch.save(ref, plain)
    net2, cfg2 = load_posenet(plain)
    assert cfg2.pose_hidden == 32 and cfg2.use_imu
    assert all(torch.equal(v, ref[k].cpu()) for k, v in net2.state_dict().items())
    # init_from a foreign file: weights-only into a new run (no optimiser/step carried over)
    both = tmp_path / "both.pt"
    torch.save({"posenet": ref, "depthnet": straight.depthnet.state_dict()}, both)
    res = train(
        tiny(shards, tmp_path / "init", stage="depth-pretrain", epochs_depth_pretrain=0, init_from=str(both))
    )
    assert res.steps == 0
    assert all(torch.equal(v, ref[k]) for k, v in res.posenet.state_dict().items())
    with pytest.raises(ck.CheckpointError, match="no tensor matches"):
        bad = tmp_path / "bad.pt"
        torch.save({"x": torch.zeros(3)}, bad)
        train(tiny(shards, tmp_path / "bad", stage="depth-pretrain", init_from=str(bad)))


def test_tensorboard_scalars_and_images_when_available(shards, tmp_path, monkeypatch):
    """With a SummaryWriter importable (a recording stand-in here: tensorboard is not installed), scalars
    and images (depth, target, warped) are written; without it the run just logs to metrics.jsonl."""
    import sys
    import types

    calls: list[tuple] = []

    class Writer:
        def __init__(self, logdir):
            calls.append(("init", logdir))

        def add_scalar(self, tag, value, step):
            calls.append(("scalar", tag, step))

        def add_image(self, tag, img, step):
            assert img.dim() == 3 and img.shape[0] in (1, 3)
            assert 0 <= float(img.min()) <= float(img.max()) <= 1
            calls.append(("image", tag, step))

        def close(self):
            calls.append(("close",))

    fake = types.ModuleType("torch.utils.tensorboard")
    fake.SummaryWriter = Writer
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", fake)
    train(tiny(shards, tmp_path / "tb", stage="depth-pretrain", epoch_size=2, image_every=1))
    tags = {c[1] for c in calls if c[0] == "image"}
    assert tags == {"depth-pretrain/depth", "depth-pretrain/target", "depth-pretrain/warped"}
    assert ("scalar", "depth-pretrain/loss", 1) in calls and calls[-1] == ("close",)


@pytest.mark.slow
def test_fine_alone_starts_from_the_coarse_export(shards, tmp_path):
    out = tmp_path / "run"
    with pytest.raises(TrainError, match="fine stage starts from the coarse PoseNet"):
        train(tiny(shards, out, stage="fine", epochs_fine=0))
    coarse = train(tiny(shards, out, stage="coarse", epochs_coarse=0, export=True, seed=1))
    assert (out / "coarse" / "export" / "pose.ts").is_file() and (out / "export" / "depth.ts").is_file()
    fine = train(
        tiny(
            shards,
            out,
            stage="fine",
            epochs_fine=0,
            seed=2,
            depth_init=str(out / "coarse" / "export" / "depth.ts"),
        )
    )
    for a, b in ((coarse.posenet, fine.posenet), (coarse.depthnet, fine.depthnet)):
        sa, sb = a.state_dict(), b.state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)
