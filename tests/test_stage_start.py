"""Where the stages start: the coarse PoseNet at the speed the labels imply, the fine DepthNet at the
data's metric depth and range, the fine PoseNet warm-up, and the paper's settings as one switch."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_shards import make_shards
from train_fixtures import tiny_config as tiny

from selfodom_model.networks import DepthNet
from selfodom_model.training import Config, WindowDataset, train
from selfodom_model.training.stage_start import auto_max_depth, init_depth_scale, search_forward_speed
from selfodom_model.training.weights import read_weights

H, W = 64, 96


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("start") / "shards"
    truth = make_shards(root, {"a": "train", "b": "train"}, n_frames=8, height=H, width=W)
    return root, truth


def steps(run: Path, stage: str) -> list[dict]:
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    return [r for r in recs if r["event"] == "step" and r["stage"] == stage]


def test_search_finds_the_speed_exact_labels_imply(shards):
    root, truth = shards
    ds = WindowDataset(root, split="train", n=3, size=(H, W), with_labels=True)
    info = search_forward_speed(ds, Config(window=3), torch.device("cpu"), n_windows=6)
    speeds = np.concatenate(
        [np.linalg.norm(np.diff(t["pose"][:, :3, 3], axis=0), axis=1) for t in truth.values()]
    )
    assert info["t_z"] == pytest.approx(float(np.median(speeds)), rel=0.1)  # forward motion along z
    assert info["implied_over_gt"] == pytest.approx(1.0, abs=0.1) and info["windows"] == 6


def test_init_depth_scale_sets_the_median_depth():
    torch.manual_seed(0)
    net = DepthNet(min_depth=0.1, max_depth=300.0)
    images = torch.rand(4, 3, H, W)
    with torch.no_grad():
        before = float(net.forward_disp(images).reciprocal().median())
    bn = {k: v.clone() for k, v in net.state_dict().items() if "running" in k}
    info = init_depth_scale(net, images, 14.0)
    assert before < 1.0 and info["median_after_m"] == pytest.approx(14.0, rel=0.02)
    assert all(torch.equal(v, net.state_dict()[k]) for k, v in bn.items())  # statistics untouched
    assert auto_max_depth(480.0, 1.0, 100.0) == 960.0 and auto_max_depth(120.0, 0.3, 100.0) == 100.0


def test_fine_keeps_backward_pixels_and_warms_the_depthnet_up(shards, tmp_path):
    root, _ = shards
    toolkit = train(tiny(root, tmp_path / "toolkit", stage="all", fine_pose_warmup=2, epochs_fine=2))
    # the paper's fresh DepthNet (and lrs) after the same coarse stage
    paper = train(
        tiny(
            root,
            tmp_path / "paper",
            stage="all",
            fine_depth_init="paper",
            fine_max_depth="paper",
            lr_fine=1e-5,
            lr_fine_depth=None,
            fine_pose_warmup=0,
        )
    )
    first_t, first_p = steps(tmp_path / "toolkit", "fine")[0], steps(tmp_path / "paper", "fine")[0]
    assert first_t["valid_bwd"] > 0.5  # the fresh DepthNet starts at the labels' metric depth
    assert first_p["valid_bwd"] < 0.05  # the paper's fresh DepthNet (0.2 m) against ~1 m per frame
    assert first_t["lr"] == 0.0 and first_t["lr_depth"] == 1e-4  # PoseNet frozen during the warm-up
    assert steps(tmp_path / "toolkit", "fine")[-1]["lr"] == 1e-5
    assert first_p["lr"] == first_p["lr_depth"] == 1e-5
    inits = [json.loads(x) for x in (tmp_path / "toolkit" / "metrics.jsonl").read_text().splitlines()]
    inits = {r["what"]: r for r in inits if r["event"] == "init"}
    assert inits["t_z bias from the labels' implied speed"]["implied_over_gt"] == pytest.approx(1.0, abs=0.15)
    assert inits["DepthNet max_depth"]["max_depth"] >= 100.0
    assert (
        toolkit.depthnet.max_depth == inits["DepthNet max_depth"]["max_depth"]
        and paper.depthnet.max_depth == 100
    )


def test_paper_recipe_sets_the_papers_values():
    c = Config(paper_recipe=True).validate()
    assert (c.lr_fine, c.lr_fine_depth, c.fine_pose_warmup) == (1e-5, None, 0)
    assert (c.coarse_t_init, c.fine_depth_init, c.fine_max_depth) == ("paper", "paper", "paper")
    assert Config().stage_lrs("fine") == [1e-5, 1e-4] and c.stage_lrs("fine") == [1e-5, 1e-5]


def test_fine_with_pseudo_depths_trains_the_posenet_alone(shards, tmp_path):
    """``fine_depth_source=pseudo`` (the paper's Ours1): fine's refine loss on the labels, no DepthNet."""
    root, _ = shards
    run = tmp_path / "ours1"
    out = train(tiny(root, run, stage="all", fine_depth_source="pseudo", export=True))
    fine = steps(run, "fine")
    assert fine and all("bwd" in r and "lr_depth" not in r for r in fine)  # refine loss, one lr group
    assert fine[0]["lr"] == 1e-5 and fine[0]["valid_bwd"] > 0.5  # paper rate, no warm-up; metric both ways
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert not [r for r in recs if r["event"] == "init" and r["stage"] == "fine"]  # no DepthNet start
    coarse_d, fine_d = (read_weights(run / s / "export" / "depth.ts", "depthnet") for s in ("coarse", "fine"))
    assert all(torch.equal(coarse_d[k], fine_d[k]) for k in coarse_d)  # DepthNet untouched
    coarse_p, fine_p = (read_weights(run / s / "export" / "pose.ts", "posenet") for s in ("coarse", "fine"))
    assert any(not torch.equal(coarse_p[k], fine_p[k]) for k in coarse_p)  # PoseNet trained
    assert out.depthnet.max_depth == 100.0
    with pytest.raises(ValueError, match="fine_depth_source"):
        Config(fine_depth_source="lidar").validate()
