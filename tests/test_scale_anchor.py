"""The fine stage's scale anchors: scale-only terms that break the refine loss's blindness to a common scale
of depth and translation (and nothing else), wired into the trainer."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from synthetic_shards import make_shards

from selfodom_model.losses import depth_scale_anchor, pose_scale_anchor, refine_loss
from selfodom_model.training import Config, WindowDataset, train

H, W = 64, 64


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("anchor") / "shards"
    make_shards(root, {"s0": "train", "s1": "train"}, n_frames=8, height=H, width=W)
    return root


def _batch(shards: Path) -> dict[str, torch.Tensor]:
    ds = WindowDataset(shards, split="train", n=3, with_labels=True, with_lidar=True)
    return {
        k: torch.stack([ds[i][k] for i in range(2)])
        for k in ("image", "pseudo_depth", "lidar_depth", "K", "gt_rel_pose")
    }


def _poses(b: dict[str, torch.Tensor]) -> torch.Tensor:
    from selfodom_data.geometry import pose_mat_to_vec

    return torch.from_numpy(pose_mat_to_vec(b["gt_rel_pose"].double().numpy())).float()


def test_depth_anchor_sees_only_the_scale():
    torch.manual_seed(0)
    d = torch.rand(2, 3, 1, 8, 8) + 0.5
    ref = d * 1.7
    assert float(depth_scale_anchor(d * 1.7, ref)) == pytest.approx(0.0, abs=1e-10)
    assert float(depth_scale_anchor(d, ref)) == pytest.approx(
        float(torch.log(torch.tensor(1.7)) ** 2), rel=1e-5
    )
    # another shape with the same geometric mean per frame costs nothing
    wobble = torch.exp(0.3 * torch.randn(2, 3, 1, 8, 8))
    wobble = wobble / torch.exp(torch.log(wobble).mean(dim=(2, 3, 4), keepdim=True))
    assert float(depth_scale_anchor(ref * wobble, ref)) == pytest.approx(0.0, abs=1e-9)
    # pixels without a reference are ignored
    sparse = ref.clone()
    sparse[..., :4] = 0
    assert float(depth_scale_anchor(ref, sparse)) == pytest.approx(0.0, abs=1e-9)


def test_pose_anchor_sees_only_the_scale():
    t = torch.tensor([[[0.0, 0.0, 0.8, 0.01, 0.0, 0.0], [0.1, 0.0, 0.6, 0.0, 0.02, 0.0]]])
    assert float(pose_scale_anchor(t, t)) == 0.0
    big = t.clone()
    big[..., :3] *= 2.0
    assert float(pose_scale_anchor(big, t)) == pytest.approx(
        float(torch.log(torch.tensor(2.0)) ** 2), rel=1e-6
    )
    still = torch.zeros_like(t)
    assert float(pose_scale_anchor(big, still)) == 0.0  # a standing reference anchors nothing


def test_refine_loss_is_scale_invariant_and_the_anchor_breaks_it(shards):
    b = _batch(shards)
    D, t, K, img = b["pseudo_depth"], _poses(b), b["K"], b["image"]
    ref = b["pseudo_depth"] * (b["lidar_depth"] > 0)
    base = refine_loss(img, D, t, K)["total"]
    for s in (0.37, 2.9):
        ts = t.clone()
        ts[..., :3] *= s
        scaled = refine_loss(img, s * D, ts, K)["total"]
        assert float(scaled) == pytest.approx(float(base), rel=1e-4)  # the paper's loss: blind to s
        anchored = float(scaled + 0.1 * depth_scale_anchor(s * D, ref))
        assert anchored - float(base + 0.1 * depth_scale_anchor(D, ref)) > 0.1 * 0.5 * float(
            torch.log(torch.tensor(s)) ** 2
        )


def _fine(shards: Path, out: Path, **kw) -> Config:
    base = dict(
        shards=str(shards),
        out=str(out),
        window=3,
        batch_size=2,
        epoch_size=4,
        workers=0,
        pose_hidden=32,
        epochs_coarse=1,
        epochs_fine=1,
        log_every=1,
        progress=False,
        export=True,
        threads=1,
        fine_pose_warmup=0,
        lr_fine=1e-4,
    )
    base.update(kw)
    return Config(**base)


@pytest.mark.slow
@pytest.mark.parametrize("anchor", ["depth", "pose"])
def test_fine_stage_trains_with_the_anchor_and_logs_it(shards, tmp_path, anchor):
    run = tmp_path / "run"
    res = train(_fine(shards, run, stage="all", fine_scale_anchor=anchor, fine_anchor_weight=0.5))
    assert res.steps == 4
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    fine_steps = [x for x in lines if x.get("event") == "step" and x["stage"] == "fine"]
    assert fine_steps and all("anchor" in x and x["anchor"] >= 0 for x in fine_steps)
    coarse_steps = [x for x in lines if x.get("event") == "step" and x["stage"] == "coarse"]
    assert coarse_steps and not any("anchor" in x for x in coarse_steps)


def test_the_paper_recipe_has_no_anchor_and_ours1_needs_none():
    from selfodom_model.training.stage_specs import stage_spec

    fine = stage_spec("fine")
    assert fine.anchor(Config(fine_scale_anchor="depth").validate()) == "depth"
    assert fine.anchor(Config(fine_scale_anchor="depth", paper_recipe=True).validate()) == "none"
    assert fine.anchor(Config(fine_scale_anchor="depth", fine_depth_source="pseudo").validate()) == "none"
    assert fine.anchor(Config(fine_scale_anchor="pose", fine_anchor_weight=0.0).validate()) == "none"
    assert stage_spec("coarse").anchor(Config(fine_scale_anchor="pose").validate()) == "none"
    with pytest.raises(ValueError, match="fine_scale_anchor"):
        Config(fine_scale_anchor="imu").validate()


@pytest.mark.slow
def test_pose_anchor_resumes_with_its_reference(shards, tmp_path):
    run = tmp_path / "run"
    cfg = _fine(shards, run, stage="all", fine_scale_anchor="pose", epochs_fine=2)
    straight = train(cfg)
    run2 = tmp_path / "run2"
    train(_fine(shards, run2, stage="all", fine_scale_anchor="pose", epochs_fine=1))
    resumed = train(_fine(shards, run2, stage="all", fine_scale_anchor="pose", epochs_fine=2, resume=True))
    assert resumed.steps == straight.steps
    a = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    b = [json.loads(x) for x in (run2 / "metrics.jsonl").read_text().splitlines()]
    last = lambda rows: [x["anchor"] for x in rows if x.get("event") == "step" and x["stage"] == "fine"][-1]  # noqa: E731
    assert last(b) == last(a) and last(a) > 0  # bit-exact: building the reference draws no random numbers
