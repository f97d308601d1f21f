"""The networks of a run: PoseNet/DepthNet built from a Config, and a trained PoseNet with its Config.

Reading weights from any file a user may hand over (RUN folder, trainer checkpoint, plain state dict,
exported TorchScript) and loading them strictly is :mod:`selfodom_model.runtime.weights`' job (shared with
evaluation); its names are re-exported here."""

from __future__ import annotations

from pathlib import Path

import torch

from selfodom_model.networks import DepthNet, PoseNet
from selfodom_model.runtime import weights as rw
from selfodom_model.runtime.torchscript import is_torchscript
from selfodom_model.runtime.weights import (
    POSENET_OPTIONS,
    load_strict,
    posenet_kwargs_from_state_dict,
    read_weights,
    weights_record,
)

from .config import Config, config_from_dict

__all__ = [
    "build_posenet",
    "build_depthnet",
    "is_torchscript",
    "read_weights",
    "weights_record",
    "load_strict",
    "posenet_kwargs_from_state_dict",
    "load_posenet",
    "POSENET_OPTIONS",
]


def build_posenet(cfg: Config, imagenet: Path | None = None) -> PoseNet:
    """PoseNet of ``cfg``; ``imagenet``: a resolved torchvision resnet18 state dict for its encoder."""
    return PoseNet(
        use_imu=cfg.use_imu,
        use_attention=cfg.attention,
        use_lstm=cfg.lstm,
        bidirectional=cfg.bidirectional,
        imagenet_weights=imagenet,
        hidden=cfg.pose_hidden,
    )


def build_depthnet(cfg: Config, imagenet: Path | None = None) -> DepthNet:
    """DepthNet of ``cfg`` (one output scale: the losses use full resolution only, and DDP then has no
    unused parameters); ``imagenet``: a resolved resnet18 state dict for its encoder."""
    return DepthNet(min_depth=cfg.min_depth, max_depth=cfg.max_depth, imagenet_weights=imagenet, num_scales=1)


def load_posenet(
    run_or_ckpt: str | Path, device: str | torch.device = "cpu", checkpoint: str | None = None
) -> tuple[PoseNet, Config]:
    """PoseNet (eval mode) and the training Config (:func:`selfodom_model.runtime.weights.load_posenet`:
    of a RUN folder, ``checkpoint`` best | last, None = best where present; the feed as a Config: the
    checkpoint's config, else the defaults with the window and resolution an export records); the network
    options (``use_imu``, ``lstm``, ...) are the loaded network's."""
    net, feed = rw.load_posenet(run_or_ckpt, device, checkpoint)
    cfg = config_from_dict(feed.config) if feed.config else Config()
    if feed.height is not None and feed.width is not None:
        cfg.height, cfg.width = feed.height, feed.width
    if feed.window is not None:
        cfg.window = feed.window
    cfg.use_imu, cfg.attention, cfg.lstm = net.use_imu, net.use_attention, net.use_lstm
    cfg.bidirectional, cfg.pose_hidden = net.bidirectional, net.hidden
    return net, cfg
