"""Validation diagnostics of a run: on held-out windows of the training split, never the test split.

The held-out part (:class:`~selfodom_model.training.data.WindowDataset` with ``part="val"``) is
``val_sequences`` plus the last ``val_fraction`` of the frames of every other training sequence; with
neither set, the diagnostics run on a fixed subset of the training windows and say so (``held_out``
False). A fixed set of at most ``val_windows`` windows, evenly spaced, is evaluated with the networks in
eval mode and without augmentation:

- ``ratio`` (p10, p90): median over intervals of |t_pred| / |t_true| (the metric-scale diagnostic; the
  shards' poses are used here only, never in a loss);
- ``depth_ratio``: median over frames of median(D) / median(LIDAR) on the pixels with a LIDAR return (D =
  the stage's depths: DepthNet, or the pseudo labels in ``coarse``);
- ``loss``: the stage loss (what ``best.pt`` is chosen by), ``valid_fwd`` / ``valid_bwd``: the valid-pixel
  fractions of the forward and backward terms (``valid_bwd`` where the stage has a backward term).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.utils.data import default_collate

from .config import Config
from .data import WindowDataset
from .stage_specs import stage_spec
from .stages import stage_loss

__all__ = ["evaluation_indices", "validate"]


def evaluation_indices(n_items: int, n_max: int) -> np.ndarray:
    """At most ``n_max`` item indices, evenly spaced over ``range(n_items)`` (fixed for a run)."""
    if n_items <= n_max:
        return np.arange(n_items)
    return np.unique(np.linspace(0, n_items - 1, n_max).round().astype(np.int64))


def _depth_ratios(depths: torch.Tensor, lidar: torch.Tensor) -> list[float]:
    out = []
    for d, lid in zip(
        depths.reshape(-1, *depths.shape[-2:]), lidar.reshape(-1, *lidar.shape[-2:]), strict=True
    ):
        m = (lid > 0) & torch.isfinite(d) & (d > 0)
        if int(m.sum()) > 0:
            out.append(float(d[m].median() / lid[m].median()))
    return out


@torch.no_grad()
def validate(
    stage: str,
    ds: WindowDataset,
    indices: np.ndarray,
    posenet: torch.nn.Module,
    depthnet: torch.nn.Module | None,
    cfg: Config,
    device: torch.device,
) -> dict[str, Any]:
    """The diagnostics of the module docstring over ``ds[indices]`` (networks in eval mode, restored)."""
    modes = (posenet.training, depthnet.training if depthnet is not None else False)
    posenet.eval()
    if depthnet is not None:
        depthnet.eval()
    ratios: list[np.ndarray] = []
    depth_r: list[float] = []
    losses, fwd, bwd, weights = [], [], [], []
    try:
        for b0 in range(0, len(indices), cfg.batch_size):
            batch = default_collate([ds[int(i)] for i in indices[b0 : b0 + cfg.batch_size]])
            L, _ = stage_loss(
                stage,
                batch,
                posenet,
                None if stage_spec(stage).label_depths(cfg) else depthnet,
                cfg,
                device,
                with_anchor=False,
            )
            gt = batch["gt_rel_pose"].to(device)[..., :3, 3].norm(dim=-1)
            tp = L["poses"][..., :3].norm(dim=-1)
            ok = gt > 1e-3
            ratios.append((tp[ok] / gt[ok]).cpu().numpy())
            if "lidar_depth" in batch:
                depth_r += _depth_ratios(L["depths"].cpu(), batch["lidar_depth"])
            b = int(batch["image"].shape[0])
            weights.append(b)
            losses.append(float(L["total"]))
            fwd.append(float(L["valid_frac"] if "valid_frac" in L else L["valid_frac_fwd"]))
            if "valid_frac_bwd" in L:
                bwd.append(float(L["valid_frac_bwd"]))
    finally:
        posenet.train(modes[0])
        if depthnet is not None:
            depthnet.train(modes[1])
    r = np.concatenate(ratios) if ratios else np.zeros(0)
    w = np.asarray(weights, dtype=np.float64)
    out: dict[str, Any] = {"windows": int(len(indices)), "loss": float(np.dot(losses, w) / w.sum())}
    if len(r):
        q10, q50, q90 = np.percentile(r, [10, 50, 90])
        out.update(ratio=float(q50), ratio_p10=float(q10), ratio_p90=float(q90))
    if depth_r:
        out["depth_ratio"] = float(np.median(depth_r))
    out["valid_fwd"] = float(np.dot(fwd, w) / w.sum())
    if bwd:
        out["valid_bwd"] = float(np.dot(bwd, w) / w.sum())
    return out
