"""The two MVSEC cameras a build can store: the left DAVIS (``davis``) and the left VI-Sensor (``visensor``).

Each becomes a :class:`CameraSetup`: its image dataset, its camchain entry, the undistort + rectify maps
onto the output grid, the stored intrinsics and ``T_cam_c0``, the stored camera frame relative to the raw
left DAVIS camera (cam0), in which MVSEC gives the GT poses and the lidar extrinsics. ``T_a_b`` maps
b-frame points to frame a; metres.

- ``davis``: cam0 (equidistant), rectified with the yaml R and P: ``T_cam_c0 = R0``.
- ``visensor``: cam2 (radtan in the released yaml; whatever model the file names is used), rectified with
  its own R and P, reached from cam0 through the chain ``T_c2_c0 = T_cn_cnm1(cam2) @ T_cn_cnm1(cam1)``.
  The VI-Sensor is mounted rotated about 180 deg about its optical axis (``T_c2_c1 ~ diag(-1, -1, 1)``),
  so its raw images are upside down; the stored camera is the rectified camera rotated by 180 deg about
  its optical axis (``F = diag(-1, -1, 1)``, principal point mirrored), so the stored images are upright,
  and pose, ``T_cam_imu``, intrinsics and depth all refer to that camera:
  ``T_cam_c0 = F @ R2 @ T_c2_c0``. (Not ``np.flipud``: that mirrors the image.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from selfodom_data.geometry import scale_intrinsics
from selfodom_data.kalibr import CameraCalib

from .calibration import MvsecCalibration
from .reader import DAVIS_HEIGHT, DAVIS_WIDTH, VISENSOR_HEIGHT, VISENSOR_WIDTH, MvsecError
from .rectification import hood_rows_rectified, rectify_maps, undistort_rectify_maps

CAMERAS = ("davis", "visensor")
IMAGE_DATASET = {"davis": "davis/left/image_raw", "visensor": "visensor/left/image_raw"}
CALIB_CAMERA = {"davis": "cam0", "visensor": "cam2"}
DEFAULT_IMU = {"davis": "davis", "visensor": "visensor"}
DEFAULT_LIDAR = {"davis": "depth_rect", "visensor": "scans"}
FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])  # 180 deg about the optical axis


@dataclass(frozen=True)
class CameraSetup:
    """What the builder needs of the stored camera (see the module docstring)."""

    name: str  # davis | visensor
    image: str  # HDF5 dataset of its raw images
    calib: CameraCalib
    map_x: np.ndarray  # (H,W) float32 raw x of every output pixel
    map_y: np.ndarray
    K_out: np.ndarray  # (3,3) stored intrinsics (pixel-centre convention)
    T_cam_c0: np.ndarray  # (4,4) stored camera <- raw left DAVIS camera
    T_cam_raw: np.ndarray  # (4,4) stored camera <- this camera's raw frame (a rotation)
    rotated_180: bool  # stored = rectified camera rotated 180 deg about its optical axis
    hood_rows: tuple[int, int]  # output rows [start, h) showing the car hood ([h, h]: none known)
    rectification: str  # attr text


def _check_resolution(cam: CameraCalib, expect: tuple[int, int]) -> None:
    res = cam.require("resolution")
    if tuple(res) != expect:
        raise MvsecError(f"{cam.source}: {cam.name}.resolution is {list(res)}, documented {list(expect)}")


def davis_setup(calib: MvsecCalibration, width: int, height: int, hood_raw_row: int) -> CameraSetup:
    """The rectified left DAVIS (cam0, equidistant) at ``width`` x ``height``."""
    cam0 = calib.cam("cam0")
    _check_resolution(cam0, (DAVIS_WIDTH, DAVIS_HEIGHT))
    map_x, map_y, K_out = rectify_maps(cam0, width, height)
    return CameraSetup(
        name="davis",
        image=IMAGE_DATASET["davis"],
        calib=cam0,
        map_x=map_x,
        map_y=map_y,
        K_out=K_out,
        T_cam_c0=cam0.R_rect4,
        T_cam_raw=cam0.R_rect4,
        rotated_180=False,
        hood_rows=hood_rows_rectified(cam0, hood_raw_row, width, height),
        rectification="cv2.fisheye equidistant undistortion; pose, T_cam_imu, intrinsics and "
        "lidar_depth in the rectified camera frame (x_rect = R x_raw, R = cam0.rectification_matrix)",
    )


def T_c2_c0(calib: MvsecCalibration) -> np.ndarray:
    """Raw left DAVIS (cam0) -> raw left VI-Sensor (cam2): ``cam2.T_cn_cnm1 @ cam1.T_cn_cnm1``."""
    return calib.cam("cam2").require("T_cn_cnm1") @ calib.cam("cam1").require("T_cn_cnm1")


def visensor_setup(calib: MvsecCalibration, width: int, height: int) -> CameraSetup:
    """The rectified (and, when mounted upside down, 180-deg rotated) left VI-Sensor (cam2)."""
    cam2 = calib.cam("cam2")
    _check_resolution(cam2, (VISENSOR_WIDTH, VISENSOR_HEIGHT))
    T20 = T_c2_c0(calib)
    R2 = cam2.R_rect
    K = np.asarray(scale_intrinsics(cam2.P_rect[:, :3], width / VISENSOR_WIDTH, height / VISENSOR_HEIGHT))
    rotated = bool((R2 @ T20[:3, :3])[1, 1] < 0)  # cam0's "down" is the rectified cam2's "up"
    R_store, K_out = R2, K
    if rotated:
        R_store = FLIP[:3, :3] @ R2
        K_out = K.copy()
        K_out[0, 2], K_out[1, 2] = (width - 1) - K[0, 2], (height - 1) - K[1, 2]
    map_x, map_y = undistort_rectify_maps(cam2, R_store, K_out, width, height)
    T_rect = np.eye(4)
    T_rect[:3, :3] = R_store
    model = cam2.distortion_model
    return CameraSetup(
        name="visensor",
        image=IMAGE_DATASET["visensor"],
        calib=cam2,
        map_x=map_x,
        map_y=map_y,
        K_out=K_out,
        T_cam_c0=T_rect @ T20,
        T_cam_raw=T_rect,
        rotated_180=rotated,
        hood_rows=(int(height), int(height)),
        rectification=_rect_text(str(model), rotated),
    )


def _rect_text(model: str, rotated: bool) -> str:
    text = (
        f"cv2 {model} undistortion (cam2); pose, T_cam_imu, intrinsics and lidar_depth in the stored "
        "camera frame (x = R x_raw, R = cam2.rectification_matrix"
    )
    if rotated:
        return text + ", then 180 deg about the optical axis: the VI-Sensor is mounted upside down)"
    return text + ")"


def camera_setup(
    calib: MvsecCalibration, camera: str, width: int, height: int, hood_raw_row: int
) -> CameraSetup:
    """:func:`davis_setup` or :func:`visensor_setup`."""
    if camera == "davis":
        return davis_setup(calib, width, height, hood_raw_row)
    if camera == "visensor":
        return visensor_setup(calib, width, height)
    raise ValueError(f"camera must be one of {CAMERAS}, got {camera!r}")


def T_cam_imu(calib: MvsecCalibration, setup: CameraSetup, imu: str) -> np.ndarray:
    """Stored camera <- IMU (4,4). The camera's own IMU: ``T_cam_raw @ <cam>.T_cam_imu`` (DAVIS:
    ``R0 @ cam0.T_cam_imu``; VI-Sensor: ``F @ R2 @ cam2.T_cam_imu``); the other rig's IMU through
    ``T_cam_c0`` and the chain (``MvsecCalibration.T_cam0_visensor_imu``)."""
    if imu == "davis":
        return setup.T_cam_c0 @ calib.cam("cam0").require("T_cam_imu")
    if setup.name == "visensor":
        return setup.T_cam_raw @ calib.cam("cam2").require("T_cam_imu")
    return setup.T_cam_c0 @ calib.T_cam0_visensor_imu()
