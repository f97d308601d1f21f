"""The fine stage's loss does not see the metric scale: refine_loss(s·D, s·t) == refine_loss(D, t).

Scaling every depth and every translation of a window by the same s > 0 leaves each warp (the projection
divides by depth), the geometric-consistency ratio and the mean-normalised smoothness unchanged, so
nothing in the paper's fine loss holds the scale (issue 18). Checked on a real batch: tiny synthetic shards
read through the real ``WindowDataset``, metric depths (the labels) and the true relative poses, for
several random s; both on :func:`selfodom_model.losses.refine_loss` and on the trainer's fine-stage loss
(:func:`selfodom_model.training.stages.stage_loss`, which is where a scale anchor would act).

**Scale anchors** (issue 18, item 2): each has its case in ``FINE_LOSS_CASES`` (``fine_scale_anchor=depth``
here; ``pose`` needs the trainer's frozen reference PoseNet, see tests/test_scale_anchor.py), as
``pytest.param({"<its config key>": <value>}, False, id="anchor-...")``: the stage-loss test then asserts that
the loss *changes* with s (the anchor breaks the invariance on purpose), while the ``paper`` case (and
``paper_recipe=true``, which must stay the paper's loss exactly) must stay invariant. An anchor that reads
the pseudo labels in fine finds them in the batch here (the loader is asked for them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_shards import make_shards
from torch.utils.data import default_collate

from selfodom_model.geometry import mat_to_pose_vec
from selfodom_model.losses import refine_loss
from selfodom_model.training import Config, WindowDataset
from selfodom_model.training.stages import stage_loss

H, W, N_WIN = 64, 96, 3
SCALES = np.exp(np.random.default_rng(18).uniform(np.log(0.25), np.log(4.0), size=4))  # random s

# (config overrides, whether the fine loss must be invariant to s); an anchor is a case with False.
# Ours1 (fine_depth_source=pseudo) keeps the fixed metric labels as its depths, so its loss does hold the
# scale: the case shows that the False branch tells a scale-holding loss apart.
FINE_LOSS_CASES = [
    pytest.param({"fine_scale_anchor": "none"}, True, id="paper"),
    pytest.param({}, False, id="default-anchored"),  # the default fine stage holds the scale (science.md)
    pytest.param({"paper_recipe": True}, True, id="paper_recipe"),
    pytest.param({"fine_depth_source": "pseudo"}, False, id="ours1-fixed-labels"),
    pytest.param({"fine_scale_anchor": "depth"}, False, id="anchor-depth"),
    pytest.param({"fine_scale_anchor": "depth", "paper_recipe": True}, True, id="paper_recipe-drops-anchor"),
]


@pytest.fixture(scope="module")
def batch(tmp_path_factory) -> dict[str, torch.Tensor]:
    """Two windows of the real loader: images, K, IMU, labels (metric depth), LIDAR, true relative poses."""
    root = tmp_path_factory.mktemp("invariance") / "shards"
    make_shards(root, {"a": "train"}, n_frames=8, height=H, width=W)
    ds = WindowDataset(Path(root), split="train", n=N_WIN, with_labels=True, with_lidar=True)
    return default_collate([ds[0], ds[3]])


def _poses(batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """(B, n-1, 6) the true T_i_ip1 as vectors, nudged so that the loss is not at its zero."""
    vec = mat_to_pose_vec(batch["gt_rel_pose"].double()).float()
    g = torch.Generator().manual_seed(0)
    return vec + 0.02 * torch.randn(vec.shape, generator=g)


def _loss_terms(L: dict[str, torch.Tensor]) -> dict[str, float]:
    return {k: float(L[k]) for k in ("total", "fwd", "bwd", "smooth", "valid_frac_fwd", "valid_frac_bwd")}


def test_refine_loss_is_invariant_to_scaling_depth_and_translation_together(batch):
    images, depths, K = batch["image"], batch["pseudo_depth"], batch["K"]
    poses = _poses(batch)
    assert float((depths > 0).float().mean()) > 0.9  # dense metric depth: every pixel takes part
    ref = _loss_terms(refine_loss(images, depths, poses, K))
    assert ref["total"] > 0 and ref["valid_frac_fwd"] > 0.5 and ref["valid_frac_bwd"] > 0.5
    for s in SCALES:
        scaled = poses.clone()
        scaled[..., :3] *= float(s)
        got = _loss_terms(refine_loss(images, depths * float(s), scaled, K))
        assert got == pytest.approx(ref, rel=2e-4, abs=1e-6), float(s)
    # the loss does see a change of scale of only one of the two (so the check above can fail)
    wrong = poses.clone()
    wrong[..., :3] *= 2.0
    assert float(refine_loss(images, depths, wrong, K)["total"]) > ref["total"] * 1.05


class _Fixed(torch.nn.Module):
    """A network stand-in that returns a given output (the stage loss is what is under test)."""

    def __init__(self, out: torch.Tensor):
        super().__init__()
        self.out = out

    def forward(self, *args: object) -> torch.Tensor:
        return self.out


@pytest.mark.parametrize("overrides,invariant", FINE_LOSS_CASES)
def test_the_fine_stage_loss_and_the_scale(batch, overrides, invariant):
    cfg = Config(window=N_WIN, **overrides).validate()
    B, n = batch["image"].shape[:2]
    depths, poses = batch["pseudo_depth"], _poses(batch)

    def fine_total(s: float) -> float:
        scaled = poses.clone()
        scaled[..., :3] *= s
        depthnet = _Fixed((depths * s).reshape(B * n, 1, H, W))
        L, _ = stage_loss("fine", batch, _Fixed(scaled), depthnet, cfg)
        return float(L["total"])

    ref = fine_total(1.0)
    got = [fine_total(float(s)) for s in SCALES]
    if invariant:
        assert got == pytest.approx([ref] * len(SCALES), rel=2e-4)
    else:  # a scale anchor: the loss must tell the scales apart
        assert max(abs(g / ref - 1.0) for g in got) > 1e-3
