"""Where a stage starts: the metric speed of the coarse PoseNet and the metric scale of the fine DepthNet.

Why (measured in the 0.2 science check, see ``docs/training.md``): with the paper's starts the
coarse PoseNet (head x0.01, bias 0) sits near zero translation for hundreds of steps before it escapes at a
chance moment, and a fresh DepthNet (median depth 0.2 m at min/max 0.1/100 m) against a PoseNet that moves
~1 m per frame leaves the backward term with no valid pixel, so the fine stage shrinks the translation to
the small depths and loses the metric scale. The rules:

- :func:`search_forward_speed` (``coarse_t_init=search``): on a few training windows, the coarse forward
  loss on the fixed metric pseudo labels for the pose (0, 0, t_z, 0, 0, 0) on a log grid of t_z; per window
  the arg min (refined by a parabola in log t), the median over windows is the bias of the head's t_z.
  No network, no ground truth: the speed the labels imply.
- :func:`init_depth_scale` (``fine_depth_init=labels``): shift the disparity head's bias so that the fresh
  DepthNet's median depth equals D*, the median of the metric depths of the training split.
- :func:`auto_max_depth` (``fine_max_depth=auto``): the depth beyond which a point moves less than half a
  pixel for the stage's typical translation, ``2 f t`` (never below ``max_depth``).
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
import torch

from selfodom_model.losses import forward_loss
from selfodom_model.networks import DepthNet
from selfodom_model.networks.depthnet import ConvBlock

from .config import Config
from .data import WindowDataset

__all__ = ["search_forward_speed", "metric_depth_median", "init_depth_scale", "auto_max_depth"]

logger = logging.getLogger(__name__)


@torch.no_grad()
def search_forward_speed(
    ds: WindowDataset,
    cfg: Config,
    device: torch.device,
    n_windows: int = 24,
    grid: int = 25,
    t_min: float = 0.02,
    t_max: float = 5.0,
) -> dict[str, Any]:
    """The forward speed (m per frame, camera z) the metric labels imply (see the module docstring).

    ``ds`` must carry ``pseudo_depth`` (a coarse dataset). Returns ``t_z`` (the median), ``p10``, ``p90``,
    ``windows`` and, as a diagnostic only, ``gt_speed`` (median |t| of the shards' poses) and their ratio.
    """
    rng = np.random.default_rng(cfg.seed)
    idx = rng.choice(len(ds), size=min(len(ds), n_windows), replace=False)
    mags = np.geomspace(t_min, t_max, grid)
    ts = np.concatenate([-mags[::-1], mags])
    step = math.log(mags[1] / mags[0])
    best, gt = [], []
    for i in idx:
        x = ds[int(i)]
        img, dep, K = x["image"][None].to(device), x["pseudo_depth"][None].to(device), x["K"][None].to(device)
        n = img.shape[1]
        losses = np.empty(len(ts))
        for j, t in enumerate(ts):
            pose = torch.zeros(1, n - 1, 6, device=device)
            pose[..., 2] = float(t)
            L = forward_loss(
                img, dep, pose, K, lambda_pho=cfg.lambda_pho, lambda_gc=cfg.lambda_gc, on_few_valid="ignore"
            )
            losses[j] = float(L["total"])
        k = int(np.argmin(losses))
        t_best = float(ts[k])
        if 0 < k < len(ts) - 1 and np.sign(ts[k - 1]) == np.sign(ts[k + 1]):
            y0, y1, y2 = losses[k - 1 : k + 2]
            den = y0 - 2 * y1 + y2
            if den > 0:  # the parabola's vertex in log |t|
                t_best = float(np.sign(ts[k]) * abs(ts[k]) * math.exp(0.5 * (y0 - y2) / den * step))
        best.append(t_best)
        gt.append(float(x["gt_rel_pose"][:, :3, 3].norm(dim=-1).median()))
    b = np.asarray(best)
    out: dict[str, Any] = {
        "t_z": float(np.median(b)),
        "p10": float(np.percentile(b, 10)),
        "p90": float(np.percentile(b, 90)),
        "windows": int(len(b)),
        "gt_speed": float(np.median(gt)),
    }
    out["implied_over_gt"] = abs(out["t_z"]) / out["gt_speed"] if out["gt_speed"] > 1e-6 else float("nan")
    return out


def metric_depth_median(ds: WindowDataset, n_windows: int = 256, seed: int = 0) -> tuple[float, str]:
    """D*: the median (m) of the training split's pseudo labels (pixels > 0) on ``n_windows`` random
    windows, or of its LIDAR depth when the stores have no labels; and which of the two it is."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(ds), size=min(len(ds), n_windows), replace=False)
    key = "pseudo_depth" if ds.with_labels else "lidar_depth"
    vals = []
    for i in idx:
        d = ds[int(i)][key][0, 0]
        vals.append(d[d > 0].flatten())
    v = torch.cat(vals)
    if len(v) == 0:
        raise ValueError(f"{ds.root}: no {key} > 0 to set the DepthNet's scale from")
    return float(v.median()), key


@torch.no_grad()
def init_depth_scale(depthnet: DepthNet, images: torch.Tensor, d_star: float) -> dict[str, float]:
    """Shift the disparity head's bias so that the median depth of ``depthnet`` on ``images`` (B,3,H,W)
    is ``d_star`` metres: ``sigma* = (1/D* - 1/max_depth) / (1/min_depth - 1/max_depth)``, ``m0`` = the
    median pre-sigmoid output, ``bias += logit(sigma*) - m0`` (the median commutes with the monotone
    disparity-to-depth map). BatchNorm statistics are left as they were. Returns what was done."""
    was = depthnet.training
    saved = {k: v.clone() for k, v in depthnet.state_dict().items() if "running" in k or "num_batches" in k}
    depthnet.train()  # the statistics the first training steps see
    lo, hi = 1.0 / depthnet.max_depth, 1.0 / depthnet.min_depth
    disp = depthnet.forward_disp(images)
    m0 = float(torch.logit(((disp - lo) / (hi - lo)).clamp(1e-6, 1 - 1e-6)).median())
    s_star = min(max((1.0 / d_star - lo) / (hi - lo), 1e-6), 1 - 1e-6)
    shift = math.log(s_star / (1 - s_star)) - m0
    head = depthnet.dispconv[0]
    assert isinstance(head, ConvBlock) and head.conv.bias is not None
    head.conv.bias.add_(shift)
    after = float(depthnet.forward_disp(images).reciprocal().median())
    depthnet.load_state_dict({**depthnet.state_dict(), **saved})
    depthnet.train(was)
    return {"target_median_m": d_star, "logit_shift": shift, "median_after_m": after}


def auto_max_depth(focal_px: float, speed_m: float, floor: float) -> float:
    """``max(floor, 2 * focal * speed)``: beyond that depth a point moves less than half a pixel for a
    translation of ``speed_m`` (sideways; forward motion moves it less), so the DepthNet need not reach it."""
    return float(max(floor, 2.0 * focal_px * abs(speed_m)))
