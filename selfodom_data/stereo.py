"""Stereo depth: a metric-depth source for any dataset with a calibrated stereo pair (no LIDAR needed).

The pair is rectified onto one pinhole grid (``cv2.stereoRectify``, ``cv2.fisheye.stereoRectify`` for
equidistant cameras; zero disparity at infinity), matched with OpenCV's semi-global block matching
(``StereoSGBM`` in its full 8-path mode ``HH``, 5x5 blocks, sub-pixel disparities in 1/16 px) and kept
only where it is confident ("sparse where confident"): the left-right check passes (the right image's own
disparity agrees within ``lr_max_diff`` px), the disparity is at least ``min_disparity`` = 4 px (farther
points are dropped: their relative error grows as 1/disparity) and both images see the point. Measured on
the synthetic EuRoC rig (752x480 and 376x240, ``docs/euroc.md``): median |rel err| about 1 % on the kept
pixels, eps within 1.2 % of eps from the true depth on every frame; the 3-way mode with a 2 px floor gave
2-3 % and up to 7 % on eps. Depth ``z = f B / d`` (metres, camera
z of the rectified left camera; 0 = none). Pixel-centre convention throughout.

Cost: two SGBM passes per pair (the left-right check) in the 8-path mode: about 1 s per 752x480 pair on
one core; see ``docs/own_data.md`` for what this buys against a LIDAR or a metric depth model.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from selfodom_data.kalibr import CameraCalib
from selfodom_data.undistort import distortion_coeffs, distortion_model, rectify_image, undistort_rectify_maps

#: SGBM settings (OpenCV names); ``min_disparity`` / ``lr_max_diff`` are the confidence filter (px).
SGBM_DEFAULTS = {
    "num_disparities": 96,
    "block_size": 5,
    "uniqueness_ratio": 10,
    "speckle_window": 100,
    "speckle_range": 2,
    "min_disparity": 4.0,
    "lr_max_diff": 1.0,
}


@dataclass(frozen=True)
class StereoRectification:
    """A stereo pair rectified onto one pinhole grid of ``size`` (width, height) pixels.

    ``R_left`` / ``R_right``: raw camera -> rectified camera (``x_rect = R x_raw``); ``K``: the rectified
    intrinsics (both cameras); ``baseline_m``: the distance between the two rectified centres (the right
    camera sits at ``+baseline`` along the rectified x axis). ``maps_left`` / ``maps_right``: the
    ``(map_x, map_y)`` of each camera onto the grid.
    """

    size: tuple[int, int]
    K: np.ndarray
    baseline_m: float
    R_left: np.ndarray
    R_right: np.ndarray
    maps_left: tuple[np.ndarray, np.ndarray]
    maps_right: tuple[np.ndarray, np.ndarray]

    @property
    def T_rect_left(self) -> np.ndarray:
        """4x4 rectified left camera <- raw left camera."""
        T = np.eye(4)
        T[:3, :3] = self.R_left
        return T

    def rectify(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw left and right images -> the rectified pair (bilinear; 0 outside the raw images)."""
        return rectify_image(left, *self.maps_left), rectify_image(right, *self.maps_right)


def stereo_rectification(
    left: CameraCalib, right: CameraCalib, T_right_left: np.ndarray
) -> StereoRectification:
    """Rectify ``left`` and ``right`` (same distortion model, same resolution) given the extrinsics
    ``T_right_left`` (left-camera points -> right camera) at the cameras' own resolution."""
    import cv2

    res_l, res_r = tuple(left.require("resolution")), tuple(right.require("resolution"))
    if res_l != res_r:
        raise left.error(
            f"{left.source}: {left.name}.resolution {list(res_l)} != {right.name}.resolution {list(res_r)}"
        )
    model = distortion_model(left)
    if distortion_model(right) != model:
        raise left.error(
            f"{left.source}: {left.name} is {model}, {right.name} is {distortion_model(right)}: "
            "a stereo pair needs one distortion model"
        )
    size = (int(res_l[0]), int(res_l[1]))
    R = np.ascontiguousarray(T_right_left[:3, :3], dtype=np.float64)
    t = np.ascontiguousarray(T_right_left[:3, 3], dtype=np.float64).reshape(3, 1)
    Dl, Dr = distortion_coeffs(left), distortion_coeffs(right)
    if model == "equidistant":
        R1, R2, P1, P2, _ = cv2.fisheye.stereoRectify(
            left.K, Dl, right.K, Dr, size, R, t, flags=cv2.CALIB_ZERO_DISPARITY, balance=0.0, fov_scale=1.0
        )
    else:
        R1, R2, P1, P2, *_ = cv2.stereoRectify(
            left.K, Dl, right.K, Dr, size, R, t, flags=cv2.CALIB_ZERO_DISPARITY, alpha=0
        )
    K = np.asarray(P1[:3, :3], dtype=np.float64)
    baseline = float(-P2[0, 3] / P2[0, 0])
    if baseline <= 0:
        raise left.error(
            f"{left.source}: {right.name} is not to the right of {left.name} after rectification "
            f"(baseline {baseline:.3f} m); swap the cameras"
        )
    return StereoRectification(
        size=size,
        K=K,
        baseline_m=baseline,
        R_left=np.asarray(R1, dtype=np.float64),
        R_right=np.asarray(R2, dtype=np.float64),
        maps_left=undistort_rectify_maps(left, R1, K, *size),
        maps_right=undistort_rectify_maps(right, R2, K, *size),
    )


def _sgbm(n_disp: int, block_size: int, uniqueness: int, speckle_window: int, speckle_range: int) -> Any:
    import cv2

    n = int(np.ceil(n_disp / 16) * 16)
    return cv2.StereoSGBM_create(  # type: ignore[attr-defined]
        minDisparity=0,
        numDisparities=n,
        blockSize=block_size,
        P1=8 * block_size * block_size,
        P2=32 * block_size * block_size,
        disp12MaxDiff=-1,
        uniquenessRatio=uniqueness,
        speckleWindowSize=speckle_window,
        speckleRange=speckle_range,
        mode=cv2.STEREO_SGBM_MODE_HH,  # all 8 paths: the 3-way and 5-path modes bias slanted walls
    )


def confident_disparity(
    left: np.ndarray,
    right: np.ndarray,
    *,
    valid: np.ndarray | None = None,
    num_disparities: int = SGBM_DEFAULTS["num_disparities"],  # type: ignore[assignment]
    block_size: int = SGBM_DEFAULTS["block_size"],  # type: ignore[assignment]
    uniqueness_ratio: int = SGBM_DEFAULTS["uniqueness_ratio"],  # type: ignore[assignment]
    speckle_window: int = SGBM_DEFAULTS["speckle_window"],  # type: ignore[assignment]
    speckle_range: int = SGBM_DEFAULTS["speckle_range"],  # type: ignore[assignment]
    min_disparity: float = SGBM_DEFAULTS["min_disparity"],
    lr_max_diff: float = SGBM_DEFAULTS["lr_max_diff"],
) -> np.ndarray:
    """Disparity (H,W) float32 px of a rectified grey uint8 pair, NaN where not confident (see the module
    docstring). ``valid``: pixels both rectified images see (others are dropped)."""
    left8 = np.ascontiguousarray(left.reshape(left.shape[:2]))
    right8 = np.ascontiguousarray(right.reshape(right.shape[:2]))
    sgbm = _sgbm(num_disparities, block_size, uniqueness_ratio, speckle_window, speckle_range)
    dl = sgbm.compute(left8, right8).astype(np.float32) / 16.0
    dr = sgbm.compute(right8[:, ::-1].copy(), left8[:, ::-1].copy()).astype(np.float32)[:, ::-1] / 16.0
    H, W = dl.shape
    cols = np.arange(W, dtype=np.float32)[None, :]
    xr = np.rint(cols - dl).astype(np.int64)
    inside = (dl > 0) & (xr >= 0) & (xr < W)
    back = np.take_along_axis(dr, np.clip(xr, 0, W - 1), axis=1)
    keep = inside & (back > 0) & (np.abs(back - dl) <= lr_max_diff) & (dl >= min_disparity)
    if valid is not None:
        keep &= valid
    return np.where(keep, dl, np.nan).astype(np.float32)


def disparity_to_depth(disparity: np.ndarray, focal_px: float, baseline_m: float) -> np.ndarray:
    """``z = f B / d`` (H,W) float32 metres; 0 where the disparity is NaN or <= 0 (pure)."""
    d = np.asarray(disparity, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    z = np.zeros(d.shape, dtype=np.float64)
    z[ok] = float(focal_px) * float(baseline_m) / d[ok]
    return z.astype(np.float32)


def stereo_depth(
    rect: StereoRectification, left_raw: np.ndarray, right_raw: np.ndarray, **sgbm: float
) -> np.ndarray:
    """Depth (H,W) float32 metres of the rectified left camera at ``rect.size`` (0 = none) from a raw grey
    pair: rectify, match (:func:`confident_disparity`), ``z = f B / d``."""
    from selfodom_data.undistort import rectify_valid_mask

    left, right = rect.rectify(left_raw, right_raw)
    raw_size = (left_raw.shape[1], left_raw.shape[0])
    valid = rectify_valid_mask(*rect.maps_left, raw_size) & rectify_valid_mask(*rect.maps_right, raw_size)
    disp = confident_disparity(left, right, valid=valid, **sgbm)  # type: ignore[arg-type]
    return disparity_to_depth(disp, rect.K[0, 0], rect.baseline_m)
