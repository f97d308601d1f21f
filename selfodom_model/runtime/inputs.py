"""The transforms a network's inputs go through, in training and in evaluation alike.

- images: (n,H,W,C) uint8 as stored -> (n,3,H,W) float32 in [0,1] (grey repeated to 3 channels), resized
  bilinearly with antialiasing to the network's resolution;
- IMU: (..., 6) readings (ax,ay,az m/s^2, wx,wy,wz rad/s) in the IMU body frame -> the frame the network
  sees (``camera``: rotated by ``R_cam_imu``; ``imu``: as stored).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from selfodom_model.geometry import imu_to_camera

__all__ = ["imu_to_frame", "to_float_images", "resize_images"]


def imu_to_frame(imu: np.ndarray, T_cam_imu: np.ndarray, frame: str) -> np.ndarray:
    """IMU readings (..., 6) in the IMU body frame -> the frame the network sees (``camera`` or ``imu``).

    Rotation only (``selfodom_model.geometry.imu_to_camera``); lever-arm terms neglected."""
    if frame == "imu":
        return np.asarray(imu, dtype=np.float32)
    if frame != "camera":
        raise ValueError(f"imu_frame must be camera or imu, got {frame!r}")
    out = imu_to_camera(
        torch.from_numpy(np.asarray(imu, dtype=np.float64)),
        torch.from_numpy(np.asarray(T_cam_imu, dtype=np.float64)),
    )
    return out.numpy().astype(np.float32)


def to_float_images(image_u8: np.ndarray) -> torch.Tensor:
    """(n,H,W,C) uint8, C in {1,3} -> (n,3,H,W) float32 in [0,1] (grey repeated to 3 channels)."""
    x = torch.from_numpy(np.ascontiguousarray(image_u8)).permute(0, 3, 1, 2).float().div_(255.0)
    return x.expand(-1, 3, -1, -1).contiguous() if x.shape[1] == 1 else x


def resize_images(x: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    """(n,C,H,W) float -> (n,C,h,w), bilinear with antialiasing, ``align_corners=False``."""
    if tuple(x.shape[-2:]) == tuple(hw):
        return x
    return F.interpolate(x, size=hw, mode="bilinear", align_corners=False, antialias=True)
