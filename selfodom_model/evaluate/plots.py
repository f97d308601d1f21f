"""PNG pictures of evaluation results (matplotlib, Agg backend; no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

from selfodom_model.evaluate.odometry import SequenceResult  # noqa: E402


def plot_trajectory_xz(result: SequenceResult, path: str | Path) -> Path:
    """Top view (x right, z forward: the KITTI camera frame's ground plane) of estimate vs GT."""
    path = Path(path)
    G, P = result.gt, result.est
    if G is None or P is None:
        raise ValueError(f"{result.name}: the result carries no trajectories (see evaluate_sequence)")
    fig, ax = plt.subplots(figsize=(6, 6), dpi=110)
    ax.plot(G[:, 0, 3], G[:, 2, 3], "k-", lw=1.5, label="ground truth")
    ax.plot(P[:, 0, 3], P[:, 2, 3], "r-", lw=1.2, label=f"estimate (align: {result.align})")
    ax.plot(G[0, 0, 3], G[0, 2, 3], "ko", ms=5, label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(
        f"{result.name}: t_rel {result.t_rel:.2f} %, r_rel {result.r_rel:.2f} deg/100m, "
        f"ATE {result.ate_rmse:.2f} m",
        fontsize=9,
    )
    _save(fig, path)
    return path


def plot_error_vs_length(result: SequenceResult, path: str | Path) -> Path:
    """Translation (%) and rotation (deg/100 m) error against segment length (devkit-style plots)."""
    path = Path(path)
    Ls = sorted(result.per_length)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    if Ls:
        t = [result.per_length[L]["t_rel"] for L in Ls]
        r = [result.per_length[L]["r_rel"] for L in Ls]
        a1.plot(Ls, t, "bo-")
        a2.plot(Ls, r, "bo-")
    for ax, lab in ((a1, "translation error [%]"), (a2, "rotation error [deg/100 m]")):
        ax.set_xlabel("path length [m]")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
    fig.suptitle(f"{result.name} (align: {result.align}, {result.segments} segments)", fontsize=10)
    _save(fig, path)
    return path


def depth_colour_range(*depths: np.ndarray | None) -> tuple[float, float]:
    """Colour range (metres) of depth pictures: the 1st..99th percentile of the first map with returns
    > 0 (1..80 m when none has any). The rule of ``selfodom-data inspect``
    (``selfodom_data.viz.pictures.depth_range``, which this wing may not import; a test keeps the two
    equal), so that equal colours mean equal metres in both wings' pictures."""
    for d in depths:
        if d is None:
            continue
        v = np.asarray(d)[np.asarray(d) > 0]
        v = v[np.isfinite(v)]
        if v.size:
            lo, hi = np.percentile(v, [1, 99])
            if hi <= lo:
                hi = lo + 1.0
            return float(lo), float(hi)
    return 1.0, 80.0


def depth_colour_norm(gt: np.ndarray, pred: np.ndarray, max_depth: float = 80.0) -> LogNorm:
    """The colour scale of a depth picture: logarithmic over :func:`depth_colour_range` of the LIDAR
    returns (of the prediction, capped at ``max_depth``, when the frame has none)."""
    vmin, vmax = depth_colour_range(gt, np.minimum(np.asarray(pred, dtype=np.float32), max_depth))
    return LogNorm(vmin=max(vmin, 1e-3), vmax=max(vmax, 2e-3))


def save_depth_png(
    image: np.ndarray,
    gt: np.ndarray,
    pred: np.ndarray,
    path: str | Path,
    max_depth: float = 80.0,
    title: str = "",
) -> Path:
    """Three panels: the image, LIDAR depth (points over the dimmed image) and the predicted depth, in
    one colour scale: turbo, **logarithmic** in metres over the LIDAR returns' 1st..99th percentile
    (:func:`depth_colour_range`; the prediction's when the frame has no return, capped at ``max_depth``),
    the scale of ``selfodom-data inspect``'s overlays."""
    path = Path(path)
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[-1] == 1:
        img = img[..., 0]
    gt = np.asarray(gt, dtype=np.float32)
    pred = np.asarray(pred, dtype=np.float32)
    norm = depth_colour_norm(gt, pred, max_depth)
    vmin, vmax = float(norm.vmin or 0.0), float(norm.vmax or 0.0)
    h, w = pred.shape
    fig_w = 9.0
    fig, axes = plt.subplots(3, 1, figsize=(fig_w, 3 * fig_w * h / w + 1.2), dpi=110, layout="constrained")
    grey = img if img.ndim == 2 else img.mean(-1)
    axes[0].imshow(img, cmap="gray" if img.ndim == 2 else None, interpolation="nearest")
    axes[0].set_title(title or "image", fontsize=9)
    axes[1].imshow(grey, cmap="gray", alpha=0.35, interpolation="nearest")
    ys, xs = np.nonzero(gt > 0)
    px_pt = fig_w * 72.0 / w  # one image pixel in points
    axes[1].scatter(
        xs,
        ys,
        c=gt[ys, xs],
        s=max(1.0, (1.5 * px_pt) ** 2),
        cmap="turbo",
        norm=norm,
        marker="s",
        linewidths=0,
    )
    axes[1].set_xlim(-0.5, w - 0.5)
    axes[1].set_ylim(h - 0.5, -0.5)
    axes[1].set_title(f"LIDAR depth [m] ({len(xs)} points)", fontsize=9)
    im = axes[2].imshow(np.clip(pred, norm.vmin, None), cmap="turbo", norm=norm, interpolation="nearest")
    axes[2].set_title("predicted depth [m]", fontsize=9)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    cb = fig.colorbar(im, ax=list(axes[1:]), fraction=0.03, pad=0.01, label="depth [m] (log scale)")
    ticks = [t for t in (1, 2, 3, 5, 7, 10, 15, 20, 30, 50, 70, 100, 150, 200, 300) if vmin <= t <= vmax]
    if ticks:
        cb.set_ticks(ticks, labels=[str(t) for t in ticks])
    cb.ax.minorticks_off()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def _save(fig: plt.Figure, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
