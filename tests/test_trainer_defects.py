"""The trainer defects found in review (issue 18, item 4), one test each; every one failed before its fix.

- predict/eval read ``last.pt`` although ``best.pt`` is written: ``--checkpoint best|last`` (best where
  present), and the checkpoint used is said;
- ``paper_recipe=true lr_fine=2e-5`` ran at 1e-5: an explicit key (YAML or override) wins over a recipe;
- ``--stage fine init_from=RUN`` re-scaled and re-ranged the trained DepthNet it had just loaded;
- the demo's fine stage (16 steps) was shorter than its 64-step PoseNet freeze: the demo's warm-up is
  shorter now, and a warm-up that covers the whole stage is warned about;
- Ours1 (``fine_depth_source=pseudo``) trained its PoseNet at 1e-6: the paper's fine rate 1e-5 now;
- a training size too small for the networks died in a torch traceback: refused before any work.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_shards import make_shards
from train_fixtures import tiny_config as tiny
from typer.testing import CliRunner

from selfodom_model.networks import DepthNet, PoseNet
from selfodom_model.training import (
    CHECKPOINT_FORMAT,
    Config,
    ConfigError,
    TrainError,
    load_config,
    load_posenet,
    pipeline_path,
    train,
)
from selfodom_model.training.config import MIN_SIZE
from selfodom_model.training.stages import steps_per_epoch

H, W = 64, 64


def records(run: Path) -> list[dict]:
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("defects") / "shards"
    make_shards(root, {"a": "train", "b": "train", "t": "test"}, n_frames=8, height=H, width=W)
    return root


@pytest.fixture(scope="module")
def pretrained(shards, tmp_path_factory) -> Path:
    """A run whose DepthNet was trained (depth-pretrain, 2 steps)."""
    run = tmp_path_factory.mktemp("pre") / "run"
    train(tiny(shards, run, stage="depth-pretrain"))
    return run


# ------------------------------------------------------------------------------ best.pt | last.pt
def _fake_run(run: Path, which: tuple[str, ...]) -> dict[str, PoseNet]:
    """A run folder whose checkpoints hold different PoseNets (window 3 at the shards' 64x64)."""
    nets = {}
    for i, name in enumerate(which):
        torch.manual_seed(i)
        net = PoseNet(use_imu=True, hidden=8, visual_dim=8, imu_hidden=4, lstm_layers=1, init_scale=1.0)
        (run / "checkpoints").mkdir(parents=True, exist_ok=True)
        cfg = {"window": 3, "height": H, "width": W, "imu_frame": "camera"}
        state = {"format": CHECKPOINT_FORMAT, "posenet": net.state_dict(), "config": cfg}
        torch.save({**state, "posenet_config": net.config}, run / "checkpoints" / f"{name}.pt")
        nets[name] = net
    return nets


def test_predict_reads_best_where_present_and_says_which(shards, tmp_path):
    from selfodom_model.eval_cli import app

    run = tmp_path / "run"
    nets = _fake_run(run, ("last", "best"))
    out = {}
    for args in ([], ["--checkpoint", "last"], ["--checkpoint", "best"]):
        pred = tmp_path / ("pred" + "_".join(args))
        r = CliRunner().invoke(app, ["predict", str(run), str(shards), "--out", str(pred), *args])
        assert r.exit_code == 0, r.output
        name = args[-1] if args else "best"
        assert f"checkpoint: {run / 'checkpoints' / (name + '.pt')}" in r.output
        doc = json.loads((pred / "predict.json").read_text())
        assert doc["checkpoint"] == str(run / "checkpoints" / f"{name}.pt")
        out[name] = np.loadtxt(pred / "t.txt")
    assert not np.allclose(out["best"], out["last"])  # the two networks differ, and best was used
    # the trainer-side loader of a run's PoseNet chooses likewise
    got, _ = load_posenet(run)
    assert all(torch.equal(v, nets["best"].state_dict()[k]) for k, v in got.state_dict().items())
    got, _ = load_posenet(run, checkpoint="last")
    assert all(torch.equal(v, nets["last"].state_dict()[k]) for k, v in got.state_dict().items())
    # no best.pt (validation never improved, or an older run): last.pt, and the output says so
    lone = tmp_path / "lone"
    _fake_run(lone, ("last",))
    r = CliRunner().invoke(app, ["predict", str(lone), str(shards), "--out", str(tmp_path / "p2")])
    assert r.exit_code == 0, r.output
    assert f"checkpoint: {lone / 'checkpoints' / 'last.pt'} (no best.pt)" in r.output
    r = CliRunner().invoke(
        app, ["predict", str(lone), str(shards), "--out", str(tmp_path / "p3"), "--checkpoint", "best"]
    )
    assert r.exit_code == 1 and "no checkpoints/best.pt" in r.output


def test_eval_depth_of_a_run_reads_best_where_present(shards, tmp_path):
    from selfodom_model.eval_cli import app

    run = tmp_path / "run"
    for i, name in enumerate(("last", "best")):
        torch.manual_seed(i)
        net = DepthNet(min_depth=0.1, max_depth=50.0 + 50 * i, num_scales=1)
        (run / "checkpoints").mkdir(parents=True, exist_ok=True)
        state = {"format": CHECKPOINT_FORMAT, "depthnet": net.state_dict(), "config": {}}
        torch.save({**state, "depth_range": [0.1, 50.0 + 50 * i]}, run / "checkpoints" / f"{name}.pt")
    docs = {}
    for args in ([], ["--checkpoint", "last"]):
        out = tmp_path / f"d{len(args)}.json"
        r = CliRunner().invoke(app, ["depth", str(run), str(shards), "--json", str(out), *args])
        assert r.exit_code == 0, r.output
        name = args[-1] if args else "best"
        assert f"checkpoint: {run / 'checkpoints' / (name + '.pt')}" in r.output
        docs[name] = json.loads(out.read_text())
        assert docs[name]["checkpoint"] == str(run / "checkpoints" / f"{name}.pt")
    assert docs["best"]["overall"]["metric"] != docs["last"]["overall"]["metric"]


# ----------------------------------------------------------------------- explicit keys win recipes
def test_an_explicit_key_wins_over_the_paper_recipe(tmp_path):
    over = load_config(None, {"paper_recipe": "true", "lr_fine": "2e-5"})
    assert (over.lr_fine, over.fine_pose_warmup, over.fine_depth_init) == (2e-5, 0, "paper")
    assert over.stage_lrs("fine") == [2e-5, 2e-5]  # lr_fine_depth: the recipe's None = lr_fine
    y = tmp_path / "mine.yaml"
    y.write_text("paper_recipe: true\nfine_pose_warmup: 8\n")
    mine = load_config(y, {"lr_fine_depth": "3e-5"})
    assert (mine.lr_fine, mine.fine_pose_warmup, mine.lr_fine_depth, mine.coarse_t_init) == (
        1e-5,
        8,
        3e-5,
        "paper",
    )
    # the bundled pipelines' keys are the defaults, so the recipe still switches them all (the demo sets
    # its short warm-up on purpose)
    for yaml_file in sorted(pipeline_path("kitti_vio").parent.glob("*.yaml")):
        paper = load_config(yaml_file, {"paper_recipe": "true"})
        assert paper.lr_fine == 1e-5 and paper.fine_max_depth == "paper", yaml_file.name
        assert paper.coarse_t_init == "paper" and paper.fine_depth_init == "paper", yaml_file.name
        assert paper.fine_pose_warmup == (8 if yaml_file.stem == "demo" else 0), yaml_file.name
    # in Python, a value that differs from the default is explicit too
    assert Config(paper_recipe=True, lr_fine=2e-5).validate().lr_fine == 2e-5
    # validate is idempotent (train() validates a copy again)
    assert load_config(None, {"paper_recipe": "true", "lr_fine": "2e-5"}).validate().lr_fine == 2e-5


# ------------------------------------------------------------- init_from keeps a trained DepthNet
@pytest.mark.slow
def test_fine_init_from_keeps_the_trained_depthnet_its_scale_and_range(shards, pretrained, tmp_path):
    before = torch.load(pretrained / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)
    res = train(tiny(shards, tmp_path / "fine", stage="fine", epochs_fine=0, init_from=str(pretrained)))
    assert all(torch.equal(v, before["depthnet"][k]) for k, v in res.depthnet.state_dict().items())
    assert (res.depthnet.min_depth, res.depthnet.max_depth) == (0.1, 100.0)
    inits = [r for r in records(tmp_path / "fine") if r["event"] == "init"]
    assert [r["what"] for r in inits] == ["DepthNet kept from init_from"]
    # the range a trainer checkpoint records (fine_max_depth=auto may have widened it) travels with it
    moved = tmp_path / "moved.pt"
    torch.save({**before, "depth_range": [0.1, 150.0]}, moved)
    res = train(tiny(shards, tmp_path / "fine2", stage="fine", epochs_fine=0, init_from=str(moved)))
    assert (res.depthnet.min_depth, res.depthnet.max_depth) == (0.1, 150.0)


@pytest.mark.slow
def test_fine_init_from_a_coarse_run_still_starts_its_untrained_depthnet(shards, tmp_path):
    coarse = tmp_path / "coarse"
    train(tiny(shards, coarse, stage="coarse", coarse_t_init="paper"))
    train(tiny(shards, tmp_path / "fine", stage="fine", epochs_fine=0, init_from=str(coarse)))
    whats = [r["what"] for r in records(tmp_path / "fine") if r["event"] == "init"]
    assert whats == ["DepthNet max_depth", "DepthNet scale from the data's median depth"]


# ----------------------------------------------------------------------- the PoseNet warm-up length
def test_the_demo_fine_stage_trains_its_posenet():
    demo = load_config(pipeline_path("demo"))
    assert steps_per_epoch(demo) * demo.epochs_fine > demo.fine_pose_warmup > 0


@pytest.mark.slow
def test_a_warmup_that_covers_the_whole_fine_stage_is_warned_about(shards, pretrained, tmp_path, caplog):
    run = tmp_path / "run"
    with caplog.at_level(logging.WARNING, logger="selfodom_model"):
        train(tiny(shards, run, stage="fine", init_from=str(pretrained), fine_pose_warmup=2))
    warned = [r for r in records(run) if r["event"] == "warning"]
    assert len(warned) == 1 and "fine_pose_warmup=2 covers all 2 steps" in warned[0]["message"]
    assert "the PoseNet never trains" in caplog.text
    run2 = tmp_path / "run2"
    train(tiny(shards, run2, stage="fine", init_from=str(pretrained), fine_pose_warmup=1))
    assert not [r for r in records(run2) if r["event"] == "warning"]


# -------------------------------------------------------------------------- Ours1 at the paper's lr
def test_ours1_trains_its_posenet_at_the_papers_fine_rate():
    assert Config(fine_depth_source="pseudo").validate().stage_lrs("fine") == [1e-5]
    vio = load_config(pipeline_path("kitti_vio"), {"fine_depth_source": "pseudo"})
    assert vio.stage_lrs("fine") == [1e-5] and vio.lr_fine == 1e-5
    assert load_config(None, {"fine_depth_source": "pseudo", "lr_fine": "1e-6"}).stage_lrs("fine") == [1e-6]
    assert Config().validate().stage_lrs("fine") == [1e-5, 1e-4]  # Ours3, the default: unchanged


# ---------------------------------------------------------------------------- too small to train
def test_the_networks_need_the_minimum_size():
    """MIN_SIZE is what the networks need, found by trying: ResNet18's 1/32 feature map must be >= 2
    pixels for the DepthNet decoder's reflection padding."""
    net = DepthNet(num_scales=1).eval()
    with torch.no_grad():
        assert net(torch.rand(1, 3, MIN_SIZE, MIN_SIZE)).shape == (1, 1, MIN_SIZE, MIN_SIZE)
        for h, w in ((MIN_SIZE - 1, 96), (96, MIN_SIZE - 1)):
            with pytest.raises(RuntimeError):
                net(torch.rand(1, 3, h, w))


def test_a_training_size_too_small_is_refused_before_any_work(tmp_path):
    with pytest.raises(ConfigError, match=f"config height=32: .*at least {MIN_SIZE} pixels"):
        load_config(None, {"height": "32", "width": "96"})
    load_config(None, {"height": str(MIN_SIZE), "width": str(MIN_SIZE)})
    small = tmp_path / "small"
    make_shards(small, {"a": "train"}, n_frames=6, height=32, width=96)  # the shards' own resolution
    with pytest.raises(TrainError, match=f"32x96.*at least {MIN_SIZE} pixels"):
        train(tiny(small, tmp_path / "run"))
    assert not (tmp_path / "run").exists()
    from selfodom_model.train_cli import app

    r = CliRunner().invoke(app, [str(small), "--out", str(tmp_path / "cli"), "height=32", "width=96"])
    assert r.exit_code == 1 and len(r.output.strip().splitlines()) == 1, r.output
    assert f"at least {MIN_SIZE} pixels" in r.output and not (tmp_path / "cli").exists()
