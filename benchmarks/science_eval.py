"""What the science instrument measures: a PoseNet, a DepthNet or a baseline on a set of benchmark drives.

Used by ``benchmarks/paper_tables.py``. Every pose figure comes from
:func:`selfodom_model.evaluate.motion.score_sequences` (devkit t_rel / r_rel with and without GT scale, ATE
SE(3), per-pair ratio, correlation, slope and rotation error), every depth figure from
:func:`selfodom_model.evaluate.depth_model.evaluate_depth_model` (metric AbsRel against LIDAR, ε μ/σ).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

SKY_M = 100.0


# ---------------------------------------------------------------------------------------------- poses
@torch.no_grad()
def predict_split(
    posenet: Any, cfg: Any, shards: Path, split: str
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``sequence -> (gt, est)`` (N,4,4) of every store of ``split``: ``posenet`` (left in eval mode by
    predict_store; callers that train on restore the mode) over the tiling windows of each store."""
    from selfodom_data.shards import open_stores
    from selfodom_model.evaluate.predict import predict_store

    size = (int(cfg.height), int(cfg.width)) if cfg.height and cfg.width else None
    out = {}
    for st in open_stores(shards, split=split):
        p = predict_store(
            posenet,
            st,
            window=int(cfg.window),
            size=size,
            imu_frame=str(cfg.imu_frame),
            use_imu=bool(cfg.use_imu),
            progress=False,
        )
        out[st.sequence] = (p.gt, p.poses)
    return out


def score_posenet(posenet: Any, cfg: Any, shards: Path, split: str) -> dict[str, Any]:
    from selfodom_model.evaluate.motion import score_sequences

    was = posenet.training
    try:
        return score_sequences(predict_split(posenet, cfg, shards, split))
    finally:
        posenet.train(was)


def score_pose_file(path: Path, shards: Path, split: str) -> dict[str, Any]:
    """Score an exported ``pose.ts`` (or run folder / checkpoint) on ``split``."""
    from selfodom_model.training import load_posenet

    net, cfg = load_posenet(path)
    return score_posenet(net, cfg, shards, split)


def training_speed(shards: Path, split: str = "train") -> float:
    """Median |t| (m per frame interval) of the ground-truth poses of ``split`` (the shortcut's speed)."""
    from selfodom_data.geometry import relative_poses
    from selfodom_data.shards import open_stores

    t = [
        np.linalg.norm(relative_poses(s["pose"])[:, :3, 3], axis=1) for s in open_stores(shards, split=split)
    ]
    return float(np.median(np.concatenate(t)))


def score_baselines(shards: Path, split: str, speed: float) -> dict[str, dict[str, Any]]:
    """The constant-speed straight predictor and gyro dead reckoning at ``speed`` m/frame on ``split``."""
    from selfodom_data.geometry import inverse_general
    from selfodom_data.shards import open_stores
    from selfodom_model.evaluate.motion import chain, constant_speed_poses, gyro_poses, score_sequences

    const, gyro = {}, {}
    for st in open_stores(shards, split=split):
        gt = st["pose"]
        gt = inverse_general(gt[0])[None] @ gt
        k = len(gt) - 1
        const[st.sequence] = (gt, chain(constant_speed_poses(k, speed)))
        gyro[st.sequence] = (gt, chain(gyro_poses(st["imu"], st["imu_timestamp"], st["T_cam_imu"], speed)))
    return {"constant": score_sequences(const), "gyro": score_sequences(gyro)}


# ---------------------------------------------------------------------------------------------- depth
def score_depth_file(path: Path, shards: Path, split: str) -> dict[str, Any]:
    """Metric and median-scaled depth errors against LIDAR and ε μ/σ of a ``depth.ts`` on ``split``."""
    from selfodom_model.evaluate.depth_model import evaluate_depth_model

    r = evaluate_depth_model(path, shards, split=split, progress=False)
    return r["overall"]


# ------------------------------------------------------------------------------------- exact labels
def true_depth_at(store: Any, truth_npz: Path) -> np.ndarray:
    """True camera-z depth (N,h,w) at the store's resolution from the synth truth at an integer multiple of
    it: mean over each block (consistent with the pixel-centre scaled K); blocks touching sky -> SKY_M."""
    d = np.load(truth_npz)["depth_cam2"].astype(np.float64)[store["frame_index"]]  # (N,H,W), 0 = sky
    h, w = store.attrs["height"], store.attrs["width"]
    N, H, W = d.shape
    fy, fx = H // h, W // w
    if fy * h != H or fx * w != W:
        raise ValueError(f"truth {H}x{W} is not an integer multiple of the shards' {h}x{w}")
    blocks = d.reshape(N, h, fy, w, fx)
    out = blocks.mean(axis=(2, 4))
    out[(blocks <= 0).any(axis=(2, 4))] = SKY_M
    return out.astype(np.float32)


class LookupDepth(torch.nn.Module):
    """Returns the stored true depth of the stored image whose fingerprint (a fixed random projection of
    the pixels) is nearest to the input's: exact labels through the same labelling pass as a real model."""

    def __init__(self, fingerprints: torch.Tensor, projection: torch.Tensor, depths: torch.Tensor):
        super().__init__()
        self.fingerprints = fingerprints  # (N,F)
        self.projection = projection  # (3*h*w, F)
        self.depths = depths  # (N,1,h,w) float16 metres

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        fp = x.flatten(1) @ self.projection
        d = torch.cdist(fp, self.fingerprints)
        return self.depths[d.argmin(1)].float()


def make_lookup_model(stores: list, truth_dir: Path, path: Path, n_features: int = 32) -> Path:
    """A TorchScript :class:`LookupDepth` over every frame of ``stores`` (the true depth at shard size)."""
    g = torch.Generator().manual_seed(0)
    fps, deps = [], []
    proj = None
    for s in stores:
        im = torch.from_numpy(np.asarray(s["image"])).permute(0, 3, 1, 2).float() / 255.0
        im = im.expand(-1, 3, -1, -1) if im.shape[1] == 1 else im
        if proj is None:
            proj = torch.randn(im[0].numel(), n_features, generator=g)
        fps.append(im.flatten(1) @ proj)
        deps.append(torch.from_numpy(true_depth_at(s, truth_dir / f"{s.sequence}.npz"))[:, None].half())
    assert proj is not None, "no stores"
    torch.jit.script(LookupDepth(torch.cat(fps), proj, torch.cat(deps))).save(str(path))
    return path
