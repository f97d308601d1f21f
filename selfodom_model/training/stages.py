"""The loss of one batch in each stage, and the metric-scale diagnostic.

- ``coarse``: the forward loss with depths fixed to the shards' ``pseudo_depth`` labels (PoseNet only);
- ``fine`` and ``depth-pretrain``: the refine loss with DepthNet depths (fine with
  ``fine_depth_source=pseudo``: with the ``pseudo_depth`` labels, the paper's Ours1).

The networks run on the augmented images (bf16 under ``autocast``), the losses in float32 on the
un-augmented ones (:mod:`selfodom_model.losses`).
"""

from __future__ import annotations

import contextlib
import math
from typing import Any

import torch

from selfodom_model.losses import depth_scale_anchor, forward_loss, pose_scale_anchor, refine_loss

from .config import Config
from .data import device_images
from .errors import TrainError
from .stage_specs import stage_spec

__all__ = ["stage_loss", "translation_ratio", "steps_per_epoch"]


def stage_loss(
    stage: str,
    batch: dict[str, torch.Tensor],
    posenet: torch.nn.Module,
    depthnet: torch.nn.Module | None,
    cfg: Config,
    device: torch.device | str = "cpu",
    autocast: Any = None,
    return_images: bool = False,
    reference: torch.nn.Module | None = None,
    with_anchor: bool = True,
) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The loss of one batch in ``stage``: networks on the augmented images (bf16 under ``autocast``),
    losses in float32 on the un-augmented ones; the loss and the depths are the stage's
    (:mod:`.stage_specs`): coarse: forward loss with depths = ``pseudo_depth``; fine / depth-pretrain:
    refine loss with DepthNet depths (or the labels: :meth:`StageSpec.label_depths`).
    With a scale anchor (:meth:`StageSpec.anchor`) ``fine_anchor_weight`` times
    :func:`~selfodom_model.losses.depth_scale_anchor` (against ``pseudo_depth`` on the pixels with
    ``lidar_depth``) or :func:`~selfodom_model.losses.pose_scale_anchor` (against the frozen
    ``reference`` PoseNet) is added to the total (term ``anchor``; not with ``with_anchor=False``: the
    validation loss is the stage's photometric objective alone, comparable with and without an anchor).
    Returns (loss dict of :mod:`selfodom_model.losses` plus ``poses`` and ``depths``, the terms shown in
    logs)."""
    spec = stage_spec(stage)
    dev = torch.device(device)
    nb = dev.type == "cuda"
    images, net_in = device_images(batch, dev, nb)
    K = batch["K"].to(dev, non_blocking=nb)
    imu = batch["imu"].to(dev, non_blocking=nb) if cfg.use_imu else None
    B, n, C, H, W = images.shape
    with autocast if autocast is not None else contextlib.nullcontext():
        poses = posenet(net_in, imu)
        if spec.label_depths(cfg):
            if "pseudo_depth" not in batch:
                raise TrainError(f"the {stage} stage needs batches with pseudo_depth (labels)")
            depths = batch["pseudo_depth"].to(dev, non_blocking=nb)
        else:
            if depthnet is None:
                raise TrainError(f"the {stage} stage needs a DepthNet")
            depths = depthnet(net_in.reshape(B * n, C, H, W)).reshape(B, n, 1, H, W)
    poses, depths = poses.float(), depths.float()
    kw = dict(lambda_pho=cfg.lambda_pho, lambda_gc=cfg.lambda_gc, return_images=return_images)
    if spec.loss == "forward":
        L = forward_loss(images, depths, poses, K, **kw)
        terms = {"loss": L["total"], "pho": L["pho"], "gc": L["gc"], "valid": L["valid_frac"]}
    else:
        L = refine_loss(
            images, depths, poses, K, lambda_fb=cfg.lambda_refine, lambda_smooth=cfg.lambda_smooth, **kw
        )
        terms = {
            "loss": L["total"],
            "fwd": L["fwd"],
            "bwd": L["bwd"],
            "pho": L["pho_fwd"] + L["pho_bwd"],
            "gc": L["gc_fwd"] + L["gc_bwd"],
            "smooth": L["smooth"],
            "valid": L["valid_frac_fwd"],
            "valid_bwd": L["valid_frac_bwd"],
        }
    anchor = spec.anchor(cfg) if with_anchor else "none"
    if anchor == "depth":
        if "pseudo_depth" not in batch or "lidar_depth" not in batch:
            raise TrainError(
                f"fine_scale_anchor=depth needs batches with pseudo_depth and lidar_depth ({stage})"
            )
        lidar = batch["lidar_depth"].to(dev, non_blocking=nb)
        ref_depth = batch["pseudo_depth"].to(dev, non_blocking=nb) * (lidar > 0)
        a = depth_scale_anchor(depths, ref_depth)
    elif anchor == "pose":
        if reference is None:
            raise TrainError(f"fine_scale_anchor=pose needs the reference PoseNet ({stage})")
        with torch.no_grad(), autocast if autocast is not None else contextlib.nullcontext():
            ref_poses = reference(net_in, imu)
        a = pose_scale_anchor(poses, ref_poses.float())
    if anchor != "none":
        L = dict(L)
        L["total"] = L["total"] + float(cfg.fine_anchor_weight) * a
        terms["loss"] = L["total"]
        terms["anchor"] = a.detach()
    L = dict(L)
    L["poses"], L["depths"] = poses, depths
    if return_images:
        L["images"] = images
    return L, terms


def translation_ratio(
    poses: torch.Tensor, gt_rel: torch.Tensor, min_motion: float = 1e-3
) -> dict[str, float]:
    """Median of |t_pred| / |t_gt| over the intervals of a batch that move more than ``min_motion`` m
    (the metric-scale diagnostic: 1 = metric, anything else = scale off by that factor)."""
    tp = poses[..., :3].float().norm(dim=-1)
    tg = gt_rel[..., :3, 3].float().norm(dim=-1)
    ok = tg > min_motion
    if not bool(ok.any()):
        return {}
    return {"ratio": float((tp[ok] / tg[ok]).median())}


def steps_per_epoch(cfg: Config, world: int = 1) -> int:
    """Optimiser steps per epoch and rank (``epoch_size`` windows dealt to ``world`` ranks, batches)."""
    return math.ceil(math.ceil(cfg.epoch_size / world) / cfg.batch_size)
