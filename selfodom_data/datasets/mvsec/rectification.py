"""Undistortion + rectification onto the output grid (DAVIS: equidistant / fisheye; VI-Sensor: radtan, the
model the camchain yaml names: :mod:`selfodom_data.undistort`), and the car-hood rows."""

from __future__ import annotations

import numpy as np

from selfodom_data.geometry import scale_intrinsics
from selfodom_data.kalibr import CameraCalib
from selfodom_data.undistort import (  # noqa: F401 - re-exported: the MVSEC builder's names
    DISTORTION_MODELS,
    rectify_image,
    rectify_valid_mask,
    undistort_rectify_maps,
)

from .reader import MvsecError


def rectified_intrinsics(cam: CameraCalib, width: int, height: int) -> np.ndarray:
    """K (3,3) of the rectified camera (``projection_matrix[:, :3]``) scaled to ``width`` x ``height``."""
    w0, h0 = cam.require("resolution")
    return np.asarray(scale_intrinsics(cam.P_rect[:, :3], width / w0, height / h0), dtype=np.float64)


def _check_fisheye(cam: CameraCalib) -> None:
    if cam.require("distortion_model") != "equidistant":
        raise MvsecError(
            f"{cam.source}: {cam.name}.distortion_model is {cam.distortion_model!r}; "
            f"the DAVIS reader supports 'equidistant'"
        )
    if len(cam.D) != 4:
        raise MvsecError(f"{cam.source}: {cam.name}.distortion_coeffs has {len(cam.D)} values, need 4")


def rectify_maps(cam: CameraCalib, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(map_x, map_y, K_out)``: for every output (rectified, resized) pixel the raw-image position.

    Equidistant model through ``cv2.fisheye.initUndistortRectifyMap(K, D, R, K_out)``, where R is the
    yaml rectification matrix and ``K_out`` the rectified projection scaled to the output size, so the
    output lines up with ``depth_image_rect`` (carried to the same size) in one interpolation step.
    """
    import cv2

    _check_fisheye(cam)
    K_out = rectified_intrinsics(cam, width, height)
    mx, my = cv2.fisheye.initUndistortRectifyMap(
        cam.K, cam.D, cam.R_rect, K_out, (int(width), int(height)), cv2.CV_32FC1
    )
    return mx, my, K_out


def raw_to_rectified_points(cam: CameraCalib, pts: np.ndarray, width: int, height: int) -> np.ndarray:
    """Raw pixel positions (P,2) -> rectified output pixel positions (P,2) (fisheye undistort + R + K_out)."""
    import cv2

    _check_fisheye(cam)
    K_out = rectified_intrinsics(cam, width, height)
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 1, 2)
    return cv2.fisheye.undistortPoints(p, cam.K, cam.D, R=cam.R_rect, P=K_out).reshape(-1, 2)


def hood_rows_rectified(cam: CameraCalib, raw_first_row: int, width: int, height: int) -> tuple[int, int]:
    """Row range ``[start, height)`` of the output image covering raw rows ``>= raw_first_row``.

    ``start`` is the smallest rectified row that raw row ``raw_first_row`` maps to over all columns
    (conservative: masks a few non-hood pixels rather than leave hood pixels in).
    """
    w0, _ = cam.require("resolution")
    xs = np.arange(w0, dtype=np.float64)
    pts = np.stack([xs, np.full_like(xs, float(raw_first_row))], axis=1)
    y = raw_to_rectified_points(cam, pts, width, height)[:, 1]
    start = int(np.clip(np.floor(y.min()), 0, height))
    return start, int(height)
