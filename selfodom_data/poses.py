"""Ground-truth poses: OXTS -> T_world_imu, odometry poses -> image_02, and small SE(3) helpers. Pure numpy.

All poses are ``T_world_x`` (4,4) float64: they map points in frame x to the world frame, metres.
"""

from __future__ import annotations

import numpy as np

EARTH_RADIUS = 6378137.0  # metres (pykitti / KITTI devkit Mercator projection)


# ------------------------------------------------------------------------------------------- SE(3)
def se3_inv(T: np.ndarray) -> np.ndarray:
    """Inverse of one (4,4) or a stack (...,4,4) of rigid transforms."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def rebase(poses: np.ndarray) -> np.ndarray:
    """Express (N,4,4) ``T_world_x`` in the frame of the first pose: ``inv(T[0]) @ T[k]`` (pose[0] = I)."""
    P = np.asarray(poses, dtype=np.float64)
    out = se3_inv(P[0]) @ P
    out[0] = np.eye(4)
    return out


def change_body_frame(T_world_a: np.ndarray, T_b_a: np.ndarray) -> np.ndarray:
    """Poses of frame b rigidly attached to frame a: ``T_world_b = T_world_a @ inv(T_b_a)``."""
    return np.asarray(T_world_a, dtype=np.float64) @ se3_inv(T_b_a)


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of (...,3,3) rotation matrices."""
    tr = np.trace(np.asarray(R), axis1=-2, axis2=-1)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def path_length(poses: np.ndarray) -> float:
    """Sum of the distances between consecutive positions of (N,4,4) poses, metres."""
    p = np.asarray(poses)[:, :3, 3]
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def relative_poses(poses: np.ndarray) -> np.ndarray:
    """(N-1,4,4) ``T_i_ip1 = inv(T_world_i) @ T_world_ip1`` (pose of frame i+1 in frame i)."""
    P = np.asarray(poses, dtype=np.float64)
    return se3_inv(P[:-1]) @ P[1:]


# -------------------------------------------------------------------------------------------- OXTS
def _rot_x(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _rot_y(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def oxts_to_T_world_imu(oxts: np.ndarray, lat0: float | None = None) -> np.ndarray:
    """(N,4,4) ``T_world_imu`` from (N,>=6) OXTS rows (lat, lon [deg], alt [m], roll, pitch, yaw [rad], ...).

    pykitti 0.3.1's convention (``utils.pose_from_oxts_packet``): Mercator with
    ``scale = cos(lat0)`` (``lat0`` defaults to the first row's latitude), ``tx = scale·lon·π·er/180``,
    ``ty = scale·er·ln(tan((90 + lat)·π/360))``, ``tz = alt``, ``R = Rz(yaw)·Ry(pitch)·Rx(roll)``; the
    translation is relative to the first row, the rotation is absolute (x east, y north, z up).
    """
    o = np.asarray(oxts, dtype=np.float64)
    lat, lon, alt = o[:, 0], o[:, 1], o[:, 2]
    roll, pitch, yaw = o[:, 3], o[:, 4], o[:, 5]
    scale = np.cos((lat[0] if lat0 is None else lat0) * np.pi / 180.0)
    tx = scale * lon * np.pi * EARTH_RADIUS / 180.0
    ty = scale * EARTH_RADIUS * np.log(np.tan((90.0 + lat) * np.pi / 360.0))
    t = np.stack([tx, ty, alt], axis=1)
    T = np.zeros((len(o), 4, 4))
    T[:, :3, :3] = _rot_z(yaw) @ _rot_y(pitch) @ _rot_x(roll)
    T[:, :3, 3] = t - t[0]
    T[:, 3, 3] = 1.0
    return T


def oxts_to_camera_poses(oxts: np.ndarray, T_cam_imu: np.ndarray) -> np.ndarray:
    """Re-based camera poses (N,4,4) from OXTS rows: ``rebase(T_world_imu @ inv(T_cam_imu))``."""
    return rebase(change_body_frame(oxts_to_T_world_imu(oxts), T_cam_imu))


# --------------------------------------------------------------------------------- odometry poses
def odometry_to_cam2(T_w_cam0: np.ndarray, P_rect_02: np.ndarray) -> np.ndarray:
    """Official odometry poses of rectified cam0 -> re-based poses of image_02 (N,4,4).

    ``T2`` = identity with ``x = P_rect_02[0,3] / P_rect_02[0,0]`` maps rectified cam0 to rectified cam2
    (pykitti's convention). ``T_w2_cam2 = T2 · T_w_cam0 · inv(T2)`` (world = cam2 at the first pose of the
    file), then re-based so that pose[0] = I.
    """
    T2 = np.eye(4)
    T2[0, 3] = P_rect_02[0, 3] / P_rect_02[0, 0]
    return rebase(T2 @ np.asarray(T_w_cam0, dtype=np.float64) @ se3_inv(T2))
