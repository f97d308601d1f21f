"""Undistortion + rectification of a raw camera image onto an output pinhole grid (OpenCV maps).

Pixel-centre convention (integer pixel coordinates are pixel centres). The camera comes from a Kalibr
camchain (:class:`selfodom_data.kalibr.CameraCalib`): ``equidistant`` (``cv2.fisheye``, k1..k4) or
``radtan`` (``cv2``, k1 k2 p1 p2 [k3]).
"""

from __future__ import annotations

import numpy as np

from selfodom_data.kalibr import DISTORTION_ALIASES, CameraCalib

DISTORTION_MODELS = ("equidistant", "radtan")


def distortion_model(cam: CameraCalib) -> str:
    """The camera's model as ``equidistant`` or ``radtan`` (Kalibr names; EuRoC's ``radial-tangential``
    too); raises the camera's input error for any other."""
    model = cam.require("distortion_model")
    if str(model) not in DISTORTION_ALIASES:
        raise cam.error(
            f"{cam.source}: {cam.name}.distortion_model is {model!r}; "
            f"supported: {', '.join(DISTORTION_MODELS)}"
        )
    return DISTORTION_ALIASES[str(model)]


def distortion_coeffs(cam: CameraCalib) -> np.ndarray:
    """The coefficients, checked against the model (4 for equidistant, 4 or 5 for radtan)."""
    model, D = distortion_model(cam), np.asarray(cam.D, dtype=np.float64)
    if model == "equidistant" and len(D) != 4:
        raise cam.error(f"{cam.source}: {cam.name}.distortion_coeffs has {len(D)} values, need 4")
    if model == "radtan" and len(D) not in (4, 5):
        raise cam.error(f"{cam.source}: {cam.name}.distortion_coeffs has {len(D)} values, need 4 or 5")
    return D


def undistort_rectify_maps(
    cam: CameraCalib, R: np.ndarray, K_out: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """``(map_x, map_y)`` (height,width) float32: for every output pixel (camera ``x_out = R x_raw``,
    intrinsics ``K_out``, pixel-centre convention) its raw-image position, through the camera's model."""
    import cv2

    model, D = distortion_model(cam), distortion_coeffs(cam)
    size = (int(width), int(height))
    if model == "equidistant":
        return cv2.fisheye.initUndistortRectifyMap(cam.K, D, R, K_out, size, cv2.CV_32FC1)
    return cv2.initUndistortRectifyMap(cam.K, D, R, K_out, size, cv2.CV_32FC1)


def undistort_points(cam: CameraCalib, pts: np.ndarray, R: np.ndarray, K_out: np.ndarray) -> np.ndarray:
    """Raw pixel positions (P,2) -> output pixel positions (P,2) (camera ``x_out = R x_raw``, ``K_out``)."""
    import cv2

    model, D = distortion_model(cam), distortion_coeffs(cam)
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)  # converged to the image corners
    if model == "equidistant":
        return cv2.fisheye.undistortPoints(p, cam.K, D, R=R, P=K_out, criteria=crit).reshape(-1, 2)
    return cv2.undistortPoints(p, cam.K, D, R=R, P=K_out, criteria=crit).reshape(-1, 2)


def rectify_image(image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """Remap a raw (H0,W0[,C]) uint8 image to the output grid (bilinear; 0 outside the raw image)."""
    import cv2

    return cv2.remap(
        np.ascontiguousarray(image),
        map_x,
        map_y,
        interpolation=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )


def rectify_valid_mask(map_x: np.ndarray, map_y: np.ndarray, raw_size: tuple[int, int]) -> np.ndarray:
    """Output pixels whose bilinear footprint lies fully inside the raw image (``raw_size`` = (W0, H0))."""
    w0, h0 = raw_size
    return (map_x >= 0) & (map_y >= 0) & (map_x <= w0 - 1) & (map_y <= h0 - 1)
