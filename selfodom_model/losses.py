"""SelfOdom losses (pure torch): SSIM, photometric, geometric consistency, smoothness, window losses.

Direction convention (fixed; see ``docs/model.md``). The pose of interval i is ``T_i_ip1`` (maps points
in frame i+1 to frame i), as PoseNet predicts it.

- **forward** pair i -> i+1: target = frame i+1, source = frame i. Target pixels are back-projected with
  ``D_{i+1}``, moved into the source frame with ``T_src_tgt = T_i_ip1`` (the prediction used as is) and
  ``I_{i+1}`` is reconstructed by sampling ``I_i``; ``D_t->s`` is compared with ``D_i`` sampled there.
- **backward**: target and source swapped (target = frame i, source = frame i+1, depth ``D_i``) and the
  pose inverted, ``T_src_tgt = inv(T_i_ip1) = T_ip1_i``.

Every per-pixel term is averaged over the *valid* pixels of its pair only (target depth > 0, point in
front of the source camera, projection inside the source image; for the geometric term also sampled
source depth > 0), pooled over the batch. Never silently zero: when a pair's valid fraction falls below
``min_valid_frac`` a :class:`FewValidPixelsWarning` with the count is issued (or
:class:`FewValidPixelsError` raised with ``on_few_valid="raise"``); the loss is still the mean over the
few valid pixels. A pair with *no* valid pixel contributes 0 and is counted in ``n_empty_pairs`` of the
returned dict (plus the warning / error).

All losses run in float32 with autocast disabled (bf16 warping/SSIM is too coarse).
"""

from __future__ import annotations

import contextlib
import warnings

import torch
import torch.nn.functional as F

from .geometry import inverse_pose, pose_vec_to_mat, sample, warp_grid

__all__ = [
    "SSIM_C1",
    "SSIM_C2",
    "FewValidPixelsWarning",
    "FewValidPixelsError",
    "ssim",
    "dssim",
    "photometric_error",
    "geometric_error",
    "smoothness_loss",
    "pair_errors",
    "window_loss",
    "forward_loss",
    "backward_loss",
    "refine_loss",
]

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
ALPHA_L1 = 0.15
ALPHA_SSIM = 0.85


class FewValidPixelsWarning(UserWarning):
    """Few target pixels of a pair project inside the source image (the loss is not zeroed)."""


class FewValidPixelsError(RuntimeError):
    """Raised instead of :class:`FewValidPixelsWarning` with ``on_few_valid="raise"``."""


def _no_autocast(device: torch.device):
    try:
        return torch.autocast(device_type=device.type, enabled=False)
    except RuntimeError:  # pragma: no cover - device type without autocast support
        return contextlib.nullcontext()


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel, per-channel SSIM index (B,C,H,W) of images in [0, 1]: 3x3 mean filters on
    reflection-padded inputs, C1 = 0.01^2, C2 = 0.03^2 (biased 3x3 variances)."""
    x = F.pad(x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x = F.avg_pool2d(x, 3, 1)
    mu_y = F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * sigma_xy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
    return num / den


def dssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Structural dissimilarity ``clamp((1 - SSIM)/2, 0, 1)`` (B,C,H,W)."""
    return ((1.0 - ssim(x, y)) / 2.0).clamp(0.0, 1.0)


def photometric_error(target: torch.Tensor, recon: torch.Tensor) -> torch.Tensor:
    """``0.15 |I_t - I_s_hat| + 0.85 (1 - SSIM)/2``, averaged over channels -> (B,1,H,W)."""
    l1 = (target - recon).abs()
    return (ALPHA_L1 * l1 + ALPHA_SSIM * dssim(target, recon)).mean(1, keepdim=True)


def geometric_error(depth_t2s: torch.Tensor, depth_src_sampled: torch.Tensor) -> torch.Tensor:
    """``|D_hat_s - D_t->s| / (D_hat_s + D_t->s)`` clamped to [0, 1] (B,1,H,W); 0 for equal depths."""
    den = (depth_src_sampled + depth_t2s).clamp_min(1e-7)
    return ((depth_src_sampled - depth_t2s).abs() / den).clamp(0.0, 1.0)


def smoothness_loss(depth: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness of mean-normalised depth (B,1,H,W), weighted by ``exp(-mean_c |grad I|)``:
    ``mean |dx d*| e^{-|dx I|} + mean |dy d*| e^{-|dy I|}`` with ``d* = d / mean_HW(d)`` per image."""
    d = depth / (depth.mean(dim=(2, 3), keepdim=True) + 1e-7)
    dx = (d[..., :, 1:] - d[..., :, :-1]).abs()
    dy = (d[..., 1:, :] - d[..., :-1, :]).abs()
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def pair_errors(
    tgt_img: torch.Tensor,
    src_img: torch.Tensor,
    tgt_depth: torch.Tensor,
    src_depth: torch.Tensor | None,
    T_src_tgt: torch.Tensor,
    K: torch.Tensor,
    auto_mask: bool = False,
) -> dict[str, torch.Tensor]:
    """Per-pixel errors of reconstructing the target from the source (all (P,1,H,W) for P pairs).

    Returns ``pho``, ``gc`` (zeros when ``src_depth`` is None), ``valid`` (photometric mask),
    ``valid_gc`` (also sampled source depth > 0), ``warped`` (P,C,H,W) and ``depth_t2s``. With
    ``auto_mask`` pixels whose photometric error is not below the un-warped (identity) error are dropped
    (static scenes / camera at rest)."""
    src_hw = (int(src_img.shape[-2]), int(src_img.shape[-1]))
    grid, valid, z = warp_grid(tgt_depth, T_src_tgt, K, src_hw=src_hw)
    warped = sample(src_img, grid)
    pho = photometric_error(tgt_img, warped)
    if auto_mask:
        valid = valid * (pho < photometric_error(tgt_img, src_img)).to(valid.dtype)
    if src_depth is not None:
        d_src = sample(src_depth, grid)
        gc = geometric_error(z, d_src)
        valid_gc = valid * (d_src > 0).to(valid.dtype)
    else:
        gc = torch.zeros_like(pho)
        valid_gc = valid
    return {"pho": pho, "gc": gc, "valid": valid, "valid_gc": valid_gc, "warped": warped, "depth_t2s": z}


def _pair_means(err: torch.Tensor, mask: torch.Tensor, B: int, P: int) -> tuple[torch.Tensor, torch.Tensor]:
    """err, mask (B*P,1,H,W) -> (per-pair mean over valid pixels of the batch (P,), valid counts (P,))."""
    e = (err * mask).reshape(B, P, -1).sum(dim=(0, 2))
    n = mask.reshape(B, P, -1).sum(dim=(0, 2))
    return e / n.clamp_min(1.0), n


def _check_valid(
    counts: torch.Tensor, total: int, min_valid_frac: float, on_few_valid: str, what: str
) -> int:
    """Warn / raise for pairs with few valid pixels; returns the number of pairs with none."""
    frac = counts / float(total)
    few = (frac < min_valid_frac).nonzero().flatten().tolist()
    if few:
        detail = ", ".join(f"pair {i}: {int(counts[i])}/{total} px" for i in few)
        msg = f"{what}: few valid pixels (< {min_valid_frac:.1%}) in {detail}; loss averaged over those only"
        if on_few_valid == "raise":
            raise FewValidPixelsError(msg)
        if on_few_valid == "warn":
            warnings.warn(msg, FewValidPixelsWarning, stacklevel=3)
    return int((counts == 0).sum())


def _as_mats(poses: torch.Tensor) -> torch.Tensor:
    if poses.shape[-1] == 6:
        return pose_vec_to_mat(poses)
    if poses.shape[-2:] == (4, 4):
        return poses
    raise ValueError(
        f"poses must be (B, n-1, 6) vectors or (B, n-1, 4, 4) matrices, got {tuple(poses.shape)}"
    )


def window_loss(
    images: torch.Tensor,
    depths: torch.Tensor,
    poses: torch.Tensor,
    K: torch.Tensor,
    direction: str = "forward",
    lambda_pho: float = 1.0,
    lambda_gc: float = 0.5,
    auto_mask: bool = False,
    weight_mask: bool = False,
    min_valid_frac: float = 0.05,
    on_few_valid: str = "warn",
    return_images: bool = False,
) -> dict[str, torch.Tensor]:
    """``lambda_pho * sum_i L_pho(i) + lambda_gc * sum_i L_GC(i)`` over the n-1 pairs of a window.

    images (B,n,C,H,W) in [0,1]; depths (B,n,1,H,W) metres (network output or pseudo labels); poses
    (B,n-1,6) ``T_i_ip1`` vectors (or (B,n-1,4,4)); K (B,3,3)|(3,3) at the image resolution.
    ``direction`` "forward" or "backward" (module docstring). ``weight_mask`` multiplies the photometric
    error by ``1 - gc`` (SC-SfMLearner's self-discovered mask; off by default, not in the paper's text).
    Returns ``{"total": scalar with grad, "pho", "gc": sums over pairs (detached), "valid_frac": mean
    valid fraction, "min_valid_frac", "n_empty_pairs"}`` and, with ``return_images``, ``"warped"``
    (B,n-1,C,H,W) and ``"valid"`` (B,n-1,1,H,W)."""
    if direction not in ("forward", "backward"):
        raise ValueError(f"direction must be 'forward' or 'backward', got {direction!r}")
    if on_few_valid not in ("warn", "raise", "ignore"):
        raise ValueError(f"on_few_valid must be 'warn', 'raise' or 'ignore', got {on_few_valid!r}")
    B, n, C, H, W = images.shape
    if depths.shape != (B, n, 1, H, W):
        raise ValueError(f"depths must be {(B, n, 1, H, W)}, got {tuple(depths.shape)}")
    P = n - 1
    with _no_autocast(images.device):
        images = images.float()
        depths = depths.float()
        T = _as_mats(poses.float())
        if T.shape[:2] != (B, P):
            raise ValueError(f"poses must cover the {P} intervals of the window, got {tuple(poses.shape)}")
        K = K.float()
        K = (K.expand(B, 3, 3) if K.dim() == 2 else K).repeat_interleave(P, dim=0)
        first, second = (slice(0, P), slice(1, n))  # frames i and i+1
        if direction == "forward":
            tgt, src, T_src_tgt = second, first, T
        else:
            tgt, src, T_src_tgt = first, second, inverse_pose(T)
        ti = images[:, tgt].reshape(B * P, C, H, W)
        si = images[:, src].reshape(B * P, C, H, W)
        td = depths[:, tgt].reshape(B * P, 1, H, W)
        sd = depths[:, src].reshape(B * P, 1, H, W)
        e = pair_errors(ti, si, td, sd, T_src_tgt.reshape(B * P, 4, 4), K, auto_mask=auto_mask)
        pho_map = e["pho"] * (1.0 - e["gc"]) if weight_mask else e["pho"]
        pho, n_pho = _pair_means(pho_map, e["valid"], B, P)
        gc, _ = _pair_means(e["gc"], e["valid_gc"], B, P)
        n_empty = _check_valid(n_pho, B * H * W, min_valid_frac, on_few_valid, f"{direction} loss")
        total = lambda_pho * pho.sum() + lambda_gc * gc.sum()
        frac = n_pho / float(B * H * W)
        out = {
            "total": total,
            "pho": pho.sum().detach(),
            "gc": gc.sum().detach(),
            "valid_frac": frac.mean().detach(),
            "min_valid_frac": frac.min().detach(),
            "n_empty_pairs": torch.tensor(float(n_empty)),
        }
        if return_images:
            out["warped"] = e["warped"].detach().reshape(B, P, C, H, W)
            out["valid"] = e["valid"].detach().reshape(B, P, 1, H, W)
    return out


def forward_loss(images, depths, poses, K, **kw) -> dict[str, torch.Tensor]:
    """Forward window loss (target i+1, source i, pose T_i_ip1); see :func:`window_loss`."""
    return window_loss(images, depths, poses, K, direction="forward", **kw)


def backward_loss(images, depths, poses, K, **kw) -> dict[str, torch.Tensor]:
    """Backward window loss (target i, source i+1, pose inv(T_i_ip1)); see :func:`window_loss`."""
    return window_loss(images, depths, poses, K, direction="backward", **kw)


def refine_loss(
    images: torch.Tensor,
    depths: torch.Tensor,
    poses: torch.Tensor,
    K: torch.Tensor,
    lambda_fb: float = 1.0,
    lambda_smooth: float = 0.1,
    **kw,
) -> dict[str, torch.Tensor]:
    """``lambda5 * (forward + backward) + lambda6 * smooth`` (lambda5 = 1, lambda6 = 0.1).

    ``smooth`` = sum over the n frames of :func:`smoothness_loss` (full resolution). ``kw`` goes to
    :func:`window_loss` (lambda_pho, lambda_gc, masks, ...). Returns ``total`` (with grad) and detached
    ``fwd, pho_fwd, gc_fwd, bwd, pho_bwd, gc_bwd, smooth, valid_frac_fwd, valid_frac_bwd,
    min_valid_frac, n_empty_pairs`` (and images ``warped_fwd``, ``warped_bwd``, ... with return_images)."""
    fwd = forward_loss(images, depths, poses, K, **kw)
    bwd = backward_loss(images, depths, poses, K, **kw)
    B, n, C, H, W = images.shape
    with _no_autocast(images.device):
        smooth = (
            smoothness_loss(depths.float().reshape(B * n, 1, H, W), images.float().reshape(B * n, C, H, W))
            * n
        )
    total = lambda_fb * (fwd["total"] + bwd["total"]) + lambda_smooth * smooth
    out = {
        "total": total,
        "fwd": fwd["total"].detach(),
        "bwd": bwd["total"].detach(),
        "smooth": smooth.detach(),
        "min_valid_frac": torch.minimum(fwd["min_valid_frac"], bwd["min_valid_frac"]),
        "n_empty_pairs": fwd["n_empty_pairs"] + bwd["n_empty_pairs"],
    }
    for tag, d in (("fwd", fwd), ("bwd", bwd)):
        for k, v in d.items():
            if k not in ("total", "min_valid_frac", "n_empty_pairs"):
                out[f"{k}_{tag}"] = v
    return out


# ----------------------------------------------------------------------------------- scale anchors
def depth_scale_anchor(depths: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Scale-only term of the fine stage: the mean over frames of
    ``(mean_p log D(p) - mean_p log D_ref(p))^2`` over the pixels where ``D_ref > 0``.

    ``depths``, ``reference`` (B,n,1,H,W) metres (the reference: the ε-scaled pseudo labels). Per frame it
    constrains only the geometric mean of the depth, not its shape; it pins the one direction the refine
    loss is blind to (``refine_loss(s D, s t) = refine_loss(D, t)``). Frames without a reference pixel
    contribute 0."""
    with _no_autocast(depths.device):
        d = depths.float().flatten(2)
        r = reference.float().flatten(2)
        m = r > 0
        cnt = m.sum(-1).clamp_min(1)
        ld = (torch.log(d.clamp_min(1e-6)) * m).sum(-1) / cnt
        lr = (torch.log(r.clamp_min(1e-6)) * m).sum(-1) / cnt
        has = (m.sum(-1) > 0).float()
        return ((ld - lr) ** 2 * has).sum() / has.sum().clamp_min(1.0)


def pose_scale_anchor(poses: torch.Tensor, reference: torch.Tensor, min_motion: float = 0.05) -> torch.Tensor:
    """Scale-only term against a reference PoseNet (the coarse stage's, frozen): the mean over windows of
    ``(log sum_i |t_i| - log sum_i |t_ref,i|)^2`` for windows whose reference moves more than
    ``min_motion`` m in all. ``poses``, ``reference`` (B,n-1,6) [t (m), r]; the reference carries no grad."""
    with _no_autocast(poses.device):
        lp = poses[..., :3].float().norm(dim=-1).sum(-1)
        lr = reference[..., :3].float().detach().norm(dim=-1).sum(-1)
        ok = (lr > min_motion).float()
        e = (torch.log(lp.clamp_min(1e-6)) - torch.log(lr.clamp_min(1e-6))) ** 2
        return (e * ok).sum() / ok.sum().clamp_min(1.0)
