"""SE(3) pose interpolation in time: slerp for rotation, linear for translation. Pure numpy.

Conventions: poses are 4x4 ``T_world_x`` (maps points in frame x to the world frame, metres);
quaternions are ``(w, x, y, z)`` with ``w >= 0``; times in seconds.
"""

from __future__ import annotations

import numpy as np


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (..., 4) as (w, x, y, z), ``w >= 0``.

    Shepperd's method (largest diagonal element first), stable for all rotations. Matrices that are
    only nearly orthonormal give the quaternion of a nearby rotation (the result is normalised).
    """
    R = np.asarray(R, dtype=np.float64)
    shp = R.shape[:-2]
    m = R.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    choice = np.argmax(np.concatenate([tr[:, None], diag], axis=1), axis=1)
    q = np.empty((len(m), 4))
    # case 0: trace largest
    i = choice == 0
    s = np.sqrt(np.maximum(1.0 + tr[i], 0.0)) * 2.0
    q[i, 0] = 0.25 * s
    q[i, 1] = (m[i, 2, 1] - m[i, 1, 2]) / s
    q[i, 2] = (m[i, 0, 2] - m[i, 2, 0]) / s
    q[i, 3] = (m[i, 1, 0] - m[i, 0, 1]) / s
    # case 1: R00 largest
    i = choice == 1
    s = np.sqrt(np.maximum(1.0 + m[i, 0, 0] - m[i, 1, 1] - m[i, 2, 2], 0.0)) * 2.0
    q[i, 0] = (m[i, 2, 1] - m[i, 1, 2]) / s
    q[i, 1] = 0.25 * s
    q[i, 2] = (m[i, 0, 1] + m[i, 1, 0]) / s
    q[i, 3] = (m[i, 0, 2] + m[i, 2, 0]) / s
    # case 2: R11 largest
    i = choice == 2
    s = np.sqrt(np.maximum(1.0 + m[i, 1, 1] - m[i, 0, 0] - m[i, 2, 2], 0.0)) * 2.0
    q[i, 0] = (m[i, 0, 2] - m[i, 2, 0]) / s
    q[i, 1] = (m[i, 0, 1] + m[i, 1, 0]) / s
    q[i, 2] = 0.25 * s
    q[i, 3] = (m[i, 1, 2] + m[i, 2, 1]) / s
    # case 3: R22 largest
    i = choice == 3
    s = np.sqrt(np.maximum(1.0 + m[i, 2, 2] - m[i, 0, 0] - m[i, 1, 1], 0.0)) * 2.0
    q[i, 0] = (m[i, 1, 0] - m[i, 0, 1]) / s
    q[i, 1] = (m[i, 0, 2] + m[i, 2, 0]) / s
    q[i, 2] = (m[i, 1, 2] + m[i, 2, 1]) / s
    q[i, 3] = 0.25 * s
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(*shp, 4)


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) as (w, x, y, z) (normalised here) -> rotation matrices (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty((*q.shape[:-1], 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def slerp(q0: np.ndarray, q1: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions (..., 4) at fractions ``alpha`` (...,).

    Takes the short way round (flips ``q1`` when ``q0 . q1 < 0``); falls back to normalised linear
    interpolation when the two rotations are closer than 1e-6 rad.
    """
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    a = np.asarray(alpha, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    sin_t = np.sin(theta)
    small = sin_t < 1e-6
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * theta) / safe)
    w1 = np.where(small, a, np.sin(a * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def interpolate_poses(t_src: np.ndarray, T_src: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Poses (M,4,4) stamped ``t_src`` (M,) s, strictly increasing -> poses at ``t_query`` (N,) s.

    Rotation by slerp, translation linearly, between the two bracketing samples. A query equal to a
    sample time returns that sample's pose (re-orthonormalised through its quaternion). Raises
    ``ValueError`` for queries outside ``[t_src[0], t_src[-1]]`` (use ``inside_span`` to filter).
    """
    t_src = np.asarray(t_src, dtype=np.float64)
    T_src = np.asarray(T_src, dtype=np.float64)
    tq = np.asarray(t_query, dtype=np.float64)
    if t_src.ndim != 1 or T_src.shape != (len(t_src), 4, 4):
        raise ValueError(f"need t_src (M,) and T_src (M,4,4), got {t_src.shape} and {T_src.shape}")
    if len(t_src) == 0:
        raise ValueError("no poses to interpolate")
    if np.any(np.diff(t_src) <= 0):
        raise ValueError("pose timestamps must be strictly increasing")
    bad = ~inside_span(t_src, tq)
    if np.any(bad):
        raise ValueError(f"{int(bad.sum())} query time(s) outside the pose span "
                         f"[{t_src[0]:.6f}, {t_src[-1]:.6f}] s, e.g. {tq[bad][0]:.6f}")
    if len(t_src) == 1:
        return np.repeat(T_src[:1], len(tq), axis=0)
    i1 = np.clip(np.searchsorted(t_src, tq, side="right"), 1, len(t_src) - 1)
    i0 = i1 - 1
    alpha = (tq - t_src[i0]) / (t_src[i1] - t_src[i0])
    q = rotmat_to_quat(T_src[:, :3, :3])
    out = np.zeros((len(tq), 4, 4))
    out[:, :3, :3] = quat_to_rotmat(slerp(q[i0], q[i1], alpha))
    out[:, :3, 3] = (1.0 - alpha)[:, None] * T_src[i0, :3, 3] + alpha[:, None] * T_src[i1, :3, 3]
    out[:, 3, 3] = 1.0
    return out


def inside_span(t_src: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Boolean mask of query times (N,) within ``[t_src[0], t_src[-1]]``."""
    t_src = np.asarray(t_src, dtype=np.float64)
    tq = np.asarray(t_query, dtype=np.float64)
    if len(t_src) == 0:
        return np.zeros(tq.shape, dtype=bool)
    return (tq >= t_src[0]) & (tq <= t_src[-1])
