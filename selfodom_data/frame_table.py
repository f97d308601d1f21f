"""The frame table of an image-clock build: the whole arrays a store holds besides its pixels.

For frames at image stamps ``t`` (strictly increasing, seconds): the IMU block of every frame interval
(:func:`selfodom_data.imu_sync.resample_imu`), the stored camera's poses (ground truth of a body frame
interpolated at ``t``, moved to the camera with ``T_cam_body`` and re-based on the first frame; identity
without ground truth) and the window starts by time (no image step above ``gap_periods`` x the median
period inside a window). Pure (numpy); the datasets that build on image stamps (ROS bags, EuRoC) share it.
"""

from __future__ import annotations

import numpy as np

from selfodom_data.clocks import window_max_gap
from selfodom_data.geometry import change_body_frame, interpolate_poses, rebase
from selfodom_data.imu_sync import resample_imu
from selfodom_data.shards import compute_window_starts_by_time


def image_clock_table(
    t: np.ndarray,
    frame_index: np.ndarray,
    *,
    K: np.ndarray,
    T_cam_imu: np.ndarray,
    imu_t: np.ndarray,
    imu: np.ndarray,
    imu_samples: int,
    imu_max_gap: float,
    window: int,
    stride: int,
    gap_periods: float,
    gt_t: np.ndarray | None = None,
    T_world_body: np.ndarray | None = None,
    T_cam_body: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], float]:
    """The table arrays of :data:`selfodom_data.datasets.base.TABLE_ARRAYS` and the window gap bound (s).

    ``T_world_body`` (G,4,4) at ``gt_t`` must cover every ``t`` (the caller drops frames outside); without
    it the poses are the identity (a store for training only)."""
    t = np.asarray(t, dtype=np.float64)
    imu_arr, imu_ts, imu_ok = resample_imu(imu_t, imu, t, imu_samples, imu_max_gap)
    if T_world_body is not None and gt_t is not None:
        T_cb = T_cam_imu if T_cam_body is None else T_cam_body
        pose = rebase(change_body_frame(interpolate_poses(gt_t, T_world_body, t), T_cb))
    else:
        pose = np.tile(np.eye(4), (len(t), 1, 1))
    gap = window_max_gap(t, gap_periods) or float("inf")
    windows = compute_window_starts_by_time(t, window, stride, max_gap=gap)
    table = {
        "timestamp": t,
        "frame_index": np.asarray(frame_index, dtype=np.int64),
        "intrinsics": np.asarray(K, dtype=np.float64),
        "pose": pose,
        "imu": imu_arr,
        "imu_timestamp": imu_ts,
        "imu_valid": imu_ok,
        "T_cam_imu": np.asarray(T_cam_imu, dtype=np.float64),
        "window_start": windows,
    }
    return table, gap
