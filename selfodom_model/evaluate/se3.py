"""Small numpy helpers for rigid transforms used by the evaluation (pure functions, float64).

Convention: ``T_a_b`` (4,4) maps points in frame b to frame a; rotations are (3,3); angles in radians;
quaternions are ``(qx, qy, qz, qw)`` (Hamilton, scalar last, the TUM order).
"""

from __future__ import annotations

import numpy as np


def as_poses(poses: np.ndarray) -> np.ndarray:
    """(N,4,4) float64 copy of ``poses``; accepts (N,3,4) and (N,12) row-major too."""
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim == 2 and p.shape[1] == 12:
        p = p.reshape(-1, 3, 4)
    if p.ndim != 3 or p.shape[1:] not in ((3, 4), (4, 4)):
        raise ValueError(f"poses must be (N,4,4), (N,3,4) or (N,12), got {p.shape}")
    if p.shape[1] == 3:
        bottom = np.broadcast_to(np.array([0.0, 0.0, 0.0, 1.0]), (len(p), 1, 4))
        p = np.concatenate([p, bottom], axis=1)
    return p.copy()


def inv_general(T: np.ndarray) -> np.ndarray:
    """General matrix inverse of (...,4,4) transforms (what the KITTI devkit does).

    Unlike the rigid inverse ``[R^T | -R^T t]``, ``inv(A) @ A`` is the identity to machine precision even
    when the rotation block of ``A`` is slightly non-orthonormal (rounded file values), so rounding in
    the input does not show up as rotation error.
    """
    return np.linalg.inv(np.asarray(T, dtype=np.float64))


def inv_rigid(T: np.ndarray) -> np.ndarray:
    """Rigid inverse ``[R^T | -R^T t]`` of (...,4,4) transforms (exact only for orthonormal R)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (Frobenius norm, det +1) to each (...,3,3) matrix, via SVD."""
    R = np.asarray(R, dtype=np.float64)
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.zeros(R.shape[:-2] + (3,))
    D[..., 0] = 1.0
    D[..., 1] = 1.0
    D[..., 2] = d
    return U @ (D[..., :, None] * Vt)


def orthonormalize_poses(T: np.ndarray) -> np.ndarray:
    """Copy of (N,4,4) poses with each rotation block replaced by its nearest rotation."""
    out = np.array(T, dtype=np.float64, copy=True)
    out[..., :3, :3] = orthonormalize(out[..., :3, :3])
    out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    return out


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of (...,3,3) matrices as the KITTI devkit computes it:
    ``acos(clamp(0.5 * (trace(R) - 1), -1, 1))``."""
    R = np.asarray(R, dtype=np.float64)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    return np.arccos(np.clip(c, -1.0, 1.0))


def skew(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def so3_exp(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (...,3,3) from axis-angle vectors (...,3) (Rodrigues)."""
    r = np.asarray(r, dtype=np.float64)
    th = np.linalg.norm(r, axis=-1)[..., None, None]
    K = skew(r)
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th**2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    return np.eye(3) + a * K + b * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Axis-angle vectors (...,3) of rotation matrices (...,3,3); angle in [0, pi]."""
    R = orthonormalize(R)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
                 axis=-1)
    s = 0.5 * np.linalg.norm(w, axis=-1)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    th = np.arctan2(s, c)
    small = s < 1e-8
    scale = np.where(small, 0.5 + th**2 / 12.0, th / (2.0 * np.where(small, 1.0, np.sin(th))))
    out = scale[..., None] * w
    # near pi: w vanishes; recover the axis from R + I (column with the largest diagonal)
    near_pi = small & (c < 0)
    if np.any(near_pi):
        Rp = R[near_pi]
        B = 0.5 * (Rp + np.eye(3))
        k = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
        col = B[np.arange(len(B)), :, k]
        axis = col / np.linalg.norm(col, axis=-1, keepdims=True)
        out[near_pi] = axis * th[near_pi][..., None]
    return out


def pose_vec_to_mat_np(vec: np.ndarray) -> np.ndarray:
    """(...,6) vectors (tx,ty,tz, rx,ry,rz) -> (...,4,4) ``[R(r) | t]`` (translation metres, axis-angle)."""
    vec = np.asarray(vec, dtype=np.float64)
    out = np.zeros(vec.shape[:-1] + (4, 4))
    out[..., :3, :3] = so3_exp(vec[..., 3:6])
    out[..., :3, 3] = vec[..., :3]
    out[..., 3, 3] = 1.0
    return out


def pose_mat_to_vec_np(T: np.ndarray) -> np.ndarray:
    """Inverse of ``pose_vec_to_mat_np``: (...,4,4) -> (...,6) (tx,ty,tz, rx,ry,rz)."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[..., :3, 3], so3_log(T[..., :3, :3])], axis=-1)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """(...,4) quaternions (qx,qy,qz,qw), normalised here, -> (...,3,3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """(...,3,3) rotation matrices -> (...,4) unit quaternions (qx,qy,qz,qw) with qw >= 0."""
    R = orthonormalize(R)
    flat = R.reshape(-1, 3, 3)
    out = np.empty((len(flat), 4))
    for i, m in enumerate(flat):
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = 2.0 * np.sqrt(tr + 1.0)
            out[i] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            out[i] = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            out[i] = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            out[i] = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    out /= np.linalg.norm(out, axis=-1, keepdims=True)
    out[out[:, 3] < 0] *= -1.0
    return out.reshape(R.shape[:-2] + (4,))


def relative_to_first(poses: np.ndarray) -> np.ndarray:
    """Re-anchor (N,4,4) poses so that the first is the identity: ``inv(P0) @ P_i`` (general inverse)."""
    P = as_poses(poses)
    return inv_general(P[0])[None] @ P
