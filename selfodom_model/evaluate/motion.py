"""Per-pair motion metrics and the shortcut baselines (pure numpy).

A median translation ratio alone cannot tell a network that tracks the speed from one that predicts the
training median: these metrics can. For per-interval relative poses ``T_i_ip1`` (pose of camera i+1 in
camera i, metres), predicted and true:

- ``ratio_*``: |t_pred| / |t_true| over the *moving* intervals (|t_true| > ``min_motion`` m); median, p10,
  p90;
- ``corr``: Pearson correlation of |t_pred| with |t_true| over every interval (a stop counts); 0 when
  either side is constant (a constant predictor tracks nothing);
- ``slope``, ``intercept``: least squares |t_pred| = intercept + slope |t_true| over every interval (1, 0
  for a network that tracks the speed; 0, median for a constant);
- ``rot_err_deg``: angle of ``R_pred^T R_true`` per interval (deg), mean and median.

Baselines (the floors a learned model must beat), as relative poses of the stored camera:

- :func:`constant_speed_poses`: straight ahead (camera +z) at a fixed speed per frame, no rotation;
- :func:`gyro_poses`: rotation integrated from the gyroscope samples of each frame interval (trapezoid
  rates, composed right-to-left in time), moved into the camera frame with ``T_cam_imu``, translation as
  the constant-speed baseline.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from selfodom_data.geometry import as_poses, orthonormalize, relative_poses, rotation_angle, so3_exp
from selfodom_model.evaluate.odometry import LENGTHS, evaluate_sequence

__all__ = [
    "MotionMetrics",
    "motion_metrics",
    "constant_speed_poses",
    "gyro_poses",
    "chain",
    "score_sequences",
]

MIN_MOTION_M = 0.05  # intervals shorter than this are stops for the ratio (0.5 m/s at 10 Hz)


@dataclass
class MotionMetrics:
    """Per-interval agreement of a predicted motion with the truth (see the module docstring)."""

    pairs: int
    moving: int
    ratio_median: float
    ratio_p10: float
    ratio_p90: float
    corr: float
    slope: float
    intercept: float
    rot_err_deg_mean: float
    rot_err_deg_median: float
    speed_true_median: float  # m per interval, moving intervals
    speed_pred_median: float

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def _check(pred_rel: np.ndarray, gt_rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    P, G = as_poses(pred_rel), as_poses(gt_rel)
    if P.shape != G.shape:
        raise ValueError(f"predicted {P.shape} and true {G.shape} relative poses differ in shape")
    if len(P) < 2:
        raise ValueError(f"need at least 2 intervals, got {len(P)}")
    return P, G


def motion_metrics(
    pred_rel: np.ndarray, gt_rel: np.ndarray, min_motion: float = MIN_MOTION_M
) -> MotionMetrics:
    """Metrics of (K,4,4) predicted against (K,4,4) true relative poses ``T_i_ip1``."""
    P, G = _check(pred_rel, gt_rel)
    p = np.linalg.norm(P[:, :3, 3], axis=1)
    g = np.linalg.norm(G[:, :3, 3], axis=1)
    moving = g > min_motion
    r = p[moving] / g[moving] if moving.any() else np.full(1, np.nan)
    q10, q50, q90 = np.percentile(r, [10, 50, 90])
    vg, vp = float(np.var(g)), float(np.var(p))
    cov = float(np.mean((g - g.mean()) * (p - p.mean())))
    const_g, const_p = (np.sqrt(v) <= 1e-6 * max(float(x.mean()), 1e-9) for v, x in ((vg, g), (vp, p)))
    corr = 0.0 if const_g or const_p else cov / np.sqrt(vg * vp)  # a constant (to rounding) tracks nothing
    slope = 0.0 if const_p and not const_g else cov / vg if not const_g else float("nan")
    intercept = float(p.mean() - slope * g.mean()) if np.isfinite(slope) else float("nan")
    E = np.einsum("kji,kjl->kil", P[:, :3, :3], G[:, :3, :3])  # R_pred^T R_true
    rot = np.degrees(rotation_angle(E))
    return MotionMetrics(
        pairs=len(p),
        moving=int(moving.sum()),
        ratio_median=float(q50),
        ratio_p10=float(q10),
        ratio_p90=float(q90),
        corr=float(corr),
        slope=float(slope),
        intercept=intercept,
        rot_err_deg_mean=float(rot.mean()),
        rot_err_deg_median=float(np.median(rot)),
        speed_true_median=float(np.median(g[moving])) if moving.any() else float("nan"),
        speed_pred_median=float(np.median(p[moving])) if moving.any() else float("nan"),
    )


def constant_speed_poses(n_intervals: int, speed: float) -> np.ndarray:
    """(K,4,4) relative poses: ``speed`` metres along camera +z per interval, no rotation."""
    T = np.tile(np.eye(4), (int(n_intervals), 1, 1))
    T[:, 2, 3] = float(speed)
    return T


def gyro_poses(imu: np.ndarray, imu_t: np.ndarray, T_cam_imu: np.ndarray, speed: float) -> np.ndarray:
    """(K,4,4) relative camera poses from the gyroscope of each interval plus constant forward speed.

    ``imu`` (K,m,6) [ax ay az wx wy wz] in the IMU frame (rad/s), ``imu_t`` (K,m) sample times (s) from
    frame i to frame i+1 (the shard's ``imu`` / ``imu_timestamp``). ``R_bi_bip1 = prod_k exp(w_k dt_k)`` with
    the mean rate of consecutive samples; ``R_ci_cip1 = R_cam_imu R_bi_bip1 R_cam_imu^T``."""
    w = np.asarray(imu, float)[..., 3:6]
    t = np.asarray(imu_t, float)
    if w.ndim != 3 or t.shape != w.shape[:2]:
        raise ValueError(f"imu (K,m,6) and imu_t (K,m) expected, got {np.shape(imu)} and {t.shape}")
    K, m = t.shape
    R = np.tile(np.eye(3), (K, 1, 1))
    for k in range(m - 1):
        dt = (t[:, k + 1] - t[:, k])[:, None]
        R = R @ so3_exp(0.5 * (w[:, k] + w[:, k + 1]) * dt)
    Rci = orthonormalize(np.asarray(T_cam_imu, float)[:3, :3])  # stored calibrations may be float32
    T = constant_speed_poses(K, speed)
    T[:, :3, :3] = Rci[None] @ R @ Rci.T[None]
    return T


def chain(rel: np.ndarray) -> np.ndarray:
    """(K+1,4,4) poses ``T_world_cam`` (world = the first camera) from (K,4,4) relative poses."""
    R = as_poses(rel)
    out = np.empty((len(R) + 1, 4, 4))
    out[0] = np.eye(4)
    for i, T in enumerate(R):
        out[i + 1] = out[i] @ T
    return out


def _nanmean(values: list[float]) -> float:
    """Mean of the finite values (nan when none: e.g. no sequence long enough for a devkit segment)."""
    v = [x for x in values if np.isfinite(x)]
    return float(np.mean(v)) if v else float("nan")


def score_sequences(
    trajectories: Mapping[str, tuple[np.ndarray, np.ndarray]], lengths: tuple[int, ...] = LENGTHS
) -> dict[str, Any]:
    """Every figure of a pose row over several sequences: ``name -> (gt, est)`` (N,4,4) ``T_world_cam``.

    Per sequence and as the plain mean over sequences (the paper's "avg"): devkit ``t_rel`` (%) / ``r_rel``
    (deg/100 m) without alignment and with the translation scaled by ground truth (``t_rel_gt`` /
    ``r_rel_gt``: LSQ scale of the positions, the paper's "GT" column), ATE RMSE after an SE(3) alignment
    (m, no scale), and the segment lengths that fit; plus :func:`motion_metrics` pooled over every
    interval of every sequence."""
    per: dict[str, dict[str, Any]] = {}
    rel_p, rel_g = [], []
    for name, (gt, est) in trajectories.items():
        G, P = as_poses(gt), as_poses(est)
        none = evaluate_sequence(G, P, "none", name=name, lengths=lengths)
        scaled = evaluate_sequence(G, P, "scale", name=name, lengths=lengths)
        se3 = evaluate_sequence(G, P, "6dof", name=name, lengths=lengths)
        per[name] = {
            "t_rel": none.t_rel,
            "r_rel": none.r_rel,
            "t_rel_gt": scaled.t_rel,
            "r_rel_gt": scaled.r_rel,
            "gt_scale": scaled.scale,
            "ate_se3": se3.ate_rmse,
            "segments": none.segments,
            "lengths": sorted(none.per_length),
            "path_m": none.path_length,
        }
        rel_p.append(relative_poses(P))
        rel_g.append(relative_poses(G))
    keys = ("t_rel", "r_rel", "t_rel_gt", "r_rel_gt", "ate_se3")
    mean = {k: _nanmean([v[k] for v in per.values()]) for k in keys}
    m = motion_metrics(np.concatenate(rel_p), np.concatenate(rel_g))
    return {"mean": mean, "motion": m.to_dict(), "sequences": per}
