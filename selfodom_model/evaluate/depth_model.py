"""Run a TorchScript depth model over shard frames and score it against ``lidar_depth``.

Model file contract (shared with ``selfodom-data label``): input (B,3,H,W) float in [0,1] (grey images
repeated to 3 channels), output depth (B,1,H,W) in metres. When the output size differs from the
shard's, the depth is resized bilinearly (``align_corners=False``) to the LIDAR map's size.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from selfodom_model.evaluate.depth import MAX_DEPTH, MIN_DEPTH, DepthAccumulator, DepthInputError


def load_depth_model(path: str | Path, device: str = "cpu", checkpoint: str | None = None) -> Any:
    """The depth model at ``path`` (eval mode): a TorchScript file, or the DepthNet of a RUN folder
    (``checkpoint`` best | last, None = best where present) or trainer checkpoint
    (:func:`selfodom_model.runtime.weights.load_depthnet`); DepthInputError naming the file when it is
    missing or unreadable."""
    from selfodom_model.runtime.torchscript import is_torchscript, load_torchscript
    from selfodom_model.runtime.weights import CheckpointError, load_depthnet

    p = Path(path)
    if p.is_dir() or (p.is_file() and not is_torchscript(p) and p.suffix in (".pt", ".pth")):
        try:
            return load_depthnet(p, device, checkpoint)[0]
        except CheckpointError as e:
            raise DepthInputError(str(e)) from None
    return load_torchscript(
        path,
        device,
        error=DepthInputError,
        missing="depth model file not found",
        unreadable="not a TorchScript model",
    )


def predict_depth(
    model: Any, images: np.ndarray, out_hw: tuple[int, int], device: str = "cpu", where: str = ""
) -> np.ndarray:
    """(B,H,W,C) uint8 -> (B,h,w) float32 depth at ``out_hw`` (bilinear when the size differs)."""
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(np.ascontiguousarray(images)).to(device=device, dtype=torch.float32).div_(255.0)
    x = x.permute(0, 3, 1, 2)
    if x.shape[1] == 1:
        x = x.expand(-1, 3, -1, -1)
    with torch.no_grad():
        d = model(x.contiguous())
    if isinstance(d, list | tuple):
        d = d[0]
    if d.ndim != 4 or d.shape[0] != x.shape[0] or d.shape[1] != 1:
        raise DepthInputError(
            f"{where}: model output shape {tuple(d.shape)}, expected (B,1,H,W) with B={x.shape[0]}"
        )
    d = d.float()
    if tuple(d.shape[-2:]) != tuple(out_hw):
        d = F.interpolate(d, size=out_hw, mode="bilinear", align_corners=False)
    return d[:, 0].cpu().numpy()


def evaluate_depth_model(
    model_path: str | Path,
    shards: str | Path,
    *,
    split: str = "test",
    sequences: list[str] | None = None,
    eigen_crop: bool = True,
    batch_size: int = 8,
    device: str = "cpu",
    png_dir: str | Path | None = None,
    n_png: int = 4,
    min_depth: float = MIN_DEPTH,
    max_depth: float = MAX_DEPTH,
    progress: bool = True,
    checkpoint: str | None = None,
) -> dict[str, Any]:
    """Metric and median-scaled depth errors and ε statistics over every frame of the split.

    ``model_path``: a TorchScript depth model, or a RUN folder / trainer checkpoint whose DepthNet is
    evaluated (``checkpoint`` best | last for a RUN folder, None = best where present). Returns ``{"model",
    "checkpoint", "split", "overall": summary, "sequences": {name: summary}, "png": [...]}`` where a
    summary is ``DepthAccumulator.summary()``.
    """
    from selfodom_data.shards import open_stores
    from selfodom_model.runtime.weights import CheckpointError, choose_checkpoint

    model = load_depth_model(model_path, device, checkpoint)
    used, note = str(model_path), ""
    if Path(model_path).is_dir():
        try:
            chosen, note = choose_checkpoint(model_path, checkpoint)
        except CheckpointError as e:  # pragma: no cover - load_depth_model raised first
            raise DepthInputError(str(e)) from None
        used = str(chosen)
    stores = open_stores(shards, split=split, sequences=sequences)
    if not stores:
        raise DepthInputError(
            f"{shards}: no sequences with split {split!r}" + (f" among {sequences}" if sequences else "")
        )
    overall = DepthAccumulator(eigen_crop, min_depth, max_depth)
    per_seq: dict[str, Any] = {}
    pngs: list[str] = []
    png_root = Path(png_dir) if png_dir else None
    total = sum(s.n_frames for s in stores)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="depth eval", unit="frame", dynamic_ncols=True)
    for st in stores:
        acc = DepthAccumulator(eigen_crop, min_depth, max_depth)
        N = st.n_frames
        png_frames = (
            set(np.linspace(0, N - 1, min(n_png, N)).round().astype(int).tolist())
            if png_root is not None
            else set()
        )
        img_a, gt_a = st.array("image"), st.array("lidar_depth")
        for b0 in range(0, N, batch_size):
            imgs = np.asarray(img_a[b0 : b0 + batch_size])
            gts = np.asarray(gt_a[b0 : b0 + batch_size])
            pred = predict_depth(model, imgs, gts.shape[-2:], device, where=f"{model_path} on {st.path}")
            bad = ~np.isfinite(pred)
            if bad.any():
                raise DepthInputError(
                    f"{model_path}: {int(bad.sum())} non-finite depth values on "
                    f"{st.path} frames {b0}..{b0 + len(imgs) - 1}"
                )
            for k in range(len(imgs)):
                acc.add(gts[k], pred[k])
                overall.add(gts[k], pred[k])
                if png_root is not None and b0 + k in png_frames:
                    from selfodom_model.evaluate.plots import save_depth_png

                    p = png_root / f"{st.dataset}_{st.sequence}_{b0 + k:06d}.png"
                    p.parent.mkdir(parents=True, exist_ok=True)
                    save_depth_png(
                        imgs[k],
                        gts[k],
                        pred[k],
                        p,
                        max_depth,
                        title=f"{st.dataset}/{st.sequence} frame {b0 + k}",
                    )
                    pngs.append(str(p))
            if bar is not None:
                bar.update(len(imgs))
        per_seq[f"{st.dataset}/{st.sequence}"] = acc.summary()
    if bar is not None:
        bar.close()
    return {
        "model": str(model_path),
        "checkpoint": used,
        "checkpoint_note": note.strip(" ()"),
        "shards": str(shards),
        "split": split,
        "overall": overall.summary(),
        "sequences": per_seq,
        "png": pngs,
    }
