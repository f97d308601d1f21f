"""A synthetic stereo-inertial rig with a LIDAR moving through the ``scene`` world: the one recording behind
``synth rosbag`` and ``synth euroc``, with exact truth.

The rig copies EuRoC's VI-Sensor: two global-shutter grey cameras 752x480 (radtan, the MH_01 calibration's
intrinsics and ``T_BS``: cam0 left, cam1 right, 11 cm apart) at 20 Hz, an IMU at 200 Hz (the body frame
``B``, EuRoC's convention: x up, y right, z forward when mounted as here), ground truth ``T_world_imu`` at
200 Hz (offset 2.5 ms from the images) and, for the bags, a 32-beam LIDAR at 10 Hz (every other image
time) 25 cm above the IMU. ``camera_model="equidistant"`` gives a fisheye cam0/cam1 instead. ``scale``
shrinks the cameras (intrinsics and size, e.g. 0.5: 376x240) for quick fixtures.

The truth (``RigRecording.truth``, saved as ``synth_truth/<seq>.npz`` by the writers) holds every time,
pose, IMU reading and calibration; depth truth is rendered by the tests in whatever camera a build
declares (``rig_world(seed, duration)`` rebuilds the world).

Frames: the trajectory frame of :class:`selfodom_data.synth.scene.Trajectory` (x forward, y left, z up)
carries the rig; ``T_traj_imu`` mounts the IMU in it, ``T_imu_cam = T_BS`` of each camera,
``T_imu_lidar`` the LIDAR (x forward, y left, z up). Images: every raw pixel is undistorted through its
camera's model (:mod:`selfodom_data.undistort`) and its ray cast into the world (so the images really are
distorted); grey = BT.601 luma, +-1 grey level of noise. IMU: the analytic specific force (gravity
included) and angular rate rotated into the IMU frame (the IMU sits at the trajectory origin: no lever
arm). Times are seconds from the first image; ``t0_ns`` is the epoch stamp of t = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from selfodom_data.geometry import inverse
from selfodom_data.kalibr import CameraCalib

T0_NS = 1_403_636_579_758_555_392  # EuRoC MH_01_easy's first image stamp
WIDTH, HEIGHT = 752, 480
CAM_HZ, IMU_HZ, GT_HZ, LIDAR_HZ = 20.0, 200.0, 200.0, 10.0
GT_OFFSET_S = 0.0025
RIG_HEIGHT_M = 1.2
# EuRoC MH_01_easy mav0/cam{0,1}/sensor.yaml (intrinsics fu fv cu cv, radtan k1 k2 p1 p2, T_BS row-major)
VI_SENSOR_CAMERAS: dict[str, dict[str, list[Any]]] = {
    "cam0": {
        "intrinsics": [458.654, 457.296, 367.215, 248.375],
        "radtan": [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05],
        "T_BS": [
            [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
            [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
            [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
            [0.0, 0.0, 0.0, 1.0],
        ],
    },
    "cam1": {
        "intrinsics": [457.587, 456.134, 379.999, 255.238],
        "radtan": [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05],
        "T_BS": [
            [0.0125552670891, -0.999755099723, 0.0182237714554, -0.0198435579556],
            [0.999598781151, 0.0130119051815, 0.0251588363115, 0.0453689425024],
            [-0.0253898008918, 0.0179005838253, 0.999517347078, 0.00786212447038],
            [0.0, 0.0, 0.0, 1.0],
        ],
    },
}
# a mild fisheye for the equidistant variant (k1..k4) with a wider field of view
EQUIDISTANT_FOCAL_SCALE = 0.78
EQUIDISTANT_COEFFS = [-0.012, 0.004, -0.0015, 0.0002]
# IMU axes in the trajectory frame: x up, y right, z forward (so the EuRoC cameras look forward)
R_TRAJ_IMU = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
LIDAR_IN_TRAJ_M = (0.0, 0.0, 0.25)
LIDAR_BEAMS, LIDAR_AZIMUTH, LIDAR_ELEVATION_DEG = 32, 1024, (10.0, -30.0)


def T_traj_imu() -> np.ndarray:
    """4x4 IMU frame -> trajectory frame (the IMU at the trajectory origin)."""
    T = np.eye(4)
    T[:3, :3] = R_TRAJ_IMU
    return T


def T_imu_lidar() -> np.ndarray:
    """4x4 LIDAR frame (x forward, y left, z up) -> IMU frame."""
    T = np.eye(4)
    T[:3, 3] = LIDAR_IN_TRAJ_M
    return inverse(T_traj_imu()) @ T


def camera_calibs(camera_model: str = "radtan", scale: float = 1.0) -> dict[str, CameraCalib]:
    """The rig's two cameras as Kalibr entries (``T_cam_imu = inv(T_BS)``; cam1 also ``T_cn_cnm1``)."""
    if camera_model not in ("radtan", "equidistant"):
        raise ValueError(f"camera_model must be radtan or equidistant, got {camera_model!r}")
    w, h = int(round(WIDTH * scale)), int(round(HEIGHT * scale))
    out: dict[str, CameraCalib] = {}
    T_ci: dict[str, np.ndarray] = {}
    for name, c in VI_SENSOR_CAMERAS.items():
        fu, fv, cu, cv = (float(x) for x in c["intrinsics"])
        D = np.array(c["radtan"], dtype=np.float64)
        if camera_model == "equidistant":
            fu, fv = fu * EQUIDISTANT_FOCAL_SCALE, fv * EQUIDISTANT_FOCAL_SCALE
            D = np.array(EQUIDISTANT_COEFFS)
        # pixel-centre scaling of the principal point: c' = (c + 0.5) s - 0.5
        intr = np.array([fu * scale, fv * scale, (cu + 0.5) * scale - 0.5, (cv + 0.5) * scale - 0.5])
        T_ci[name] = inverse(np.array(c["T_BS"]))
        out[name] = CameraCalib(
            name=name,
            source="synthetic rig",
            camera_model="pinhole",
            distortion_model=camera_model,
            distortion_coeffs=D,
            intrinsics=intr,
            resolution=(w, h),
            rectification_matrix=None,
            projection_matrix=None,
            T_cam_imu=T_ci[name],
            T_cn_cnm1=T_ci[name] @ inverse(T_ci["cam0"]) if name == "cam1" else None,
        )
    return out


def raw_pixel_rays(cam: CameraCalib) -> tuple[np.ndarray, np.ndarray]:
    """Normalised rays (H*W,3) (z = 1) of every raw pixel centre, and a validity mask (the undistortion
    round-trips to within 0.01 px through the forward model)."""
    import cv2

    from selfodom_data.undistort import distortion_coeffs, distortion_model, undistort_points

    w, h = cam.require("resolution")
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel()], 1)
    xy = undistort_points(cam, pix, np.eye(3), np.eye(3))
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    D = distortion_coeffs(cam)
    if distortion_model(cam) == "equidistant":
        back = cv2.fisheye.distortPoints(xy.reshape(-1, 1, 2), cam.K, D).reshape(-1, 2)
    else:
        back = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, D)[0].reshape(-1, 2)
    return rays, np.linalg.norm(back - pix, axis=1) < 1e-2


@dataclass
class RigRecording:
    """One synthetic recording (times in seconds from the first image; see the module docstring)."""

    seed: int
    t_cam: np.ndarray  # (N,)
    images: dict[str, np.ndarray]  # camN -> (N,H,W) uint8 raw (distorted) grey
    t_imu: np.ndarray  # (M,)
    imu: np.ndarray  # (M,6) acc xyz (m/s^2), gyro xyz (rad/s), IMU frame
    t_gt: np.ndarray  # (G,)
    T_world_imu_gt: np.ndarray  # (G,4,4)
    t_lidar: np.ndarray  # (L,)
    scans: list[np.ndarray]  # (P,4) float32 x y z (m, LIDAR frame), intensity in [0,1]
    cameras: dict[str, CameraCalib]
    T_imu_lidar: np.ndarray
    truth: dict[str, Any] = field(default_factory=dict)  # arrays for synth_truth/<seq>.npz

    @property
    def duration(self) -> float:
        return float(self.t_cam[-1])


def rig_world(seed: int, duration: float):
    """The world and trajectory of a recording (also used by tests to re-render the truth)."""
    from selfodom_data.synth.scene import Trajectory, make_world

    traj = Trajectory(seed, height=RIG_HEIGHT_M)
    return make_world(seed, traj, t_range=(-2.0, duration + 3.0)), traj


def record(
    n_frames: int = 20,
    *,
    seed: int = 0,
    camera_model: str = "radtan",
    scale: float = 1.0,
    lidar: bool = True,
    stereo: bool = True,
) -> RigRecording:
    """Render one recording of ``n_frames`` images per camera (``stereo``: cam0 and cam1, else cam0)."""
    from selfodom_data.synth.scene import World

    if n_frames < 2:
        raise ValueError(f"n_frames = {n_frames}: need at least 2 images")
    cams = camera_calibs(camera_model, scale)
    if not stereo:
        cams = {"cam0": cams["cam0"]}
    t_cam = np.arange(n_frames) / CAM_HZ
    duration = float(t_cam[-1])
    world, traj = rig_world(seed, duration)
    T_ti = T_traj_imu()

    def T_world_imu(t: np.ndarray) -> np.ndarray:
        return traj.pose(np.asarray(t, float)) @ T_ti

    T_wi_cam = T_world_imu(t_cam)
    images: dict[str, np.ndarray] = {}
    truth: dict[str, Any] = {}
    for name, cam in cams.items():
        w, h = cam.require("resolution")
        rays, ok = raw_pixel_rays(cam)
        T_ic = inverse(cam.require("T_cam_imu"))
        frames = []
        for i, T in enumerate(T_wi_cam @ T_ic[None]):
            hits = world.raycast_full(T[:3, 3], rays @ T[:3, :3].T, pixel_angle=1.0 / float(cam.K[0, 0]))
            g = (hits.rgb[:, 0] * 0.299 + hits.rgb[:, 1] * 0.587 + hits.rgb[:, 2] * 0.114).reshape(h, w)
            g[~ok.reshape(h, w)] = 0.0
            rng = np.random.default_rng(np.random.SeedSequence([int(seed), 61, i, int(name[3:])]))
            noisy = np.round(g * 255.0 + rng.normal(0.0, 1.0, g.shape))
            frames.append(np.clip(noisy, 0, 255).astype(np.uint8))
        images[name] = np.stack(frames)
        truth[f"T_world_{name}"] = T_wi_cam @ T_ic[None]
        truth[f"K_{name}"] = cam.K
        truth[f"D_{name}"] = cam.D
        truth[f"T_{name}_imu"] = cam.require("T_cam_imu")
    t_imu = np.arange(-0.1, duration + 0.1 + 1e-9, 1.0 / IMU_HZ)
    imu_traj = traj.imu(t_imu)  # (M,6) specific force, angular rate in the trajectory frame
    R_it = R_TRAJ_IMU.T
    imu = np.concatenate([imu_traj[:, :3] @ R_it.T, imu_traj[:, 3:] @ R_it.T], axis=1)
    t_gt = np.arange(-0.1 + GT_OFFSET_S, duration + 0.1, 1.0 / GT_HZ)
    T_il = T_imu_lidar()
    t_lidar = t_cam[::2].copy() if lidar else np.zeros(0)
    scans = []
    if lidar:
        dirs = World.lidar_dirs(LIDAR_BEAMS, LIDAR_AZIMUTH, elevation_deg=LIDAR_ELEVATION_DEG)
        dirs = dirs.astype(np.float32)
        for T in T_world_imu(t_lidar) @ T_il[None]:
            hh = world.raycast_full(T[:3, 3], dirs @ T[:3, :3].T.astype(np.float32), with_rgb=False)
            ok = np.isfinite(hh.t_hit) & (hh.t_hit >= 0.5) & (hh.t_hit <= 80.0)
            pts = np.concatenate([hh.t_hit[ok, None] * dirs[ok], hh.reflectance[ok, None]], axis=1)
            scans.append(pts.astype(np.float32))
    truth.update(
        seed=int(seed),
        rig_height=RIG_HEIGHT_M,
        t0_ns=T0_NS,
        t_cam=t_cam,
        T_world_imu_cam=T_wi_cam,
        t_imu=t_imu,
        imu=imu,
        t_gt=t_gt,
        T_traj_imu=T_ti,
        T_imu_lidar=T_il,
        t_lidar=t_lidar,
        camera_model=camera_model,
        scale=float(scale),
    )
    return RigRecording(
        seed=int(seed),
        t_cam=t_cam,
        images=images,
        t_imu=t_imu,
        imu=imu,
        t_gt=t_gt,
        T_world_imu_gt=T_world_imu(t_gt),
        t_lidar=t_lidar,
        scans=scans,
        cameras=cams,
        T_imu_lidar=T_il,
        truth=truth,
    )


def stamps_ns(t: np.ndarray) -> np.ndarray:
    """Seconds from the first image -> epoch nanoseconds (int64, exact to 1 ns)."""
    return T0_NS + np.round(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)
