"""LIDAR points -> sparse depth images at the source resolution or carried straight to the output size.

Pixel conventions and resizing rules: :mod:`selfodom_data.geometry.camera` (``docs/conventions.md``).

- *KITTI / monodepth2* (``one_based=True``, used at the source resolution): a point whose projection
  through KITTI's ``P_rect`` is ``(u, v)`` lands in the pixel with column ``floor(u + 0.5) - 1`` and row
  ``floor(v + 0.5) - 1`` (monodepth2's ``round(u) - 1``, "to match the KITTI MATLAB code").
- *Pixel centre* (``one_based=False``): a point lands in column ``floor(u + 0.5)``.

Several returns falling in one pixel: the nearest (smallest depth) wins. Depth is camera z (metres),
0 means no return.
"""

from __future__ import annotations

import numpy as np

from selfodom_data.geometry.camera import map_pixel_index, nearest_scatter


def _apply(points: np.ndarray, K_or_P: np.ndarray) -> np.ndarray:
    """(P,3) ``M · [X; 1]`` (or ``K · X``) in float64, written out per row: no BLAS call, so no BLAS
    thread pool (which is very slow on a busy machine) and the same bits on every machine."""
    pts = np.asarray(points)
    M = np.asarray(K_or_P, dtype=np.float64)
    if M.shape not in ((3, 3), (3, 4)):
        raise ValueError(f"projection matrix must be (3,3) or (3,4), got {M.shape}")
    x, y, z = (pts[:, i].astype(np.float64) for i in range(3))
    out = np.empty((len(pts), 3), dtype=np.float64)
    for i in range(3):
        out[:, i] = x * M[i, 0] + y * M[i, 1] + z * M[i, 2]
        if M.shape[1] == 4:
            out[:, i] += M[i, 3]
    return out


def project_points(points_cam: np.ndarray, K_or_P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous pixel coordinates ``u, v`` and camera depth ``z`` of (P,3) points (float64).

    With a (3,3) ``K`` the points are in the camera frame and ``z`` is their third coordinate; with a
    (3,4) ``P`` (e.g. KITTI ``P_rect_02`` applied to rectified-cam0 points, or
    ``P_rect_02 · R_rect_00 · T_cam0_velo`` applied to velodyne points) ``z`` is the third coordinate of
    ``P · [X; 1]``, which is z in that camera's frame. ``u, v`` are NaN where ``z <= 0``.
    """
    proj = _apply(points_cam, K_or_P)
    z = proj[:, 2]
    u = np.full(len(z), np.nan)
    v = np.full(len(z), np.nan)
    front = z > 0
    u[front] = proj[front, 0] / z[front]
    v[front] = proj[front, 1] / z[front]
    return u, v, z


def _source_pixels(
    points_cam: np.ndarray, K: np.ndarray, height: int, width: int, one_based: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns (int64) and camera z of the points that land inside the (height, width) image."""
    pts = np.asarray(points_cam)
    M = np.asarray(K, dtype=np.float64)
    if M.shape not in ((3, 3), (3, 4)):
        raise ValueError(f"projection matrix must be (3,3) or (3,4), got {M.shape}")
    t = M[:, 3] if M.shape[1] == 4 else np.zeros(3)
    xyz = np.empty((3, len(pts)))
    xyz[:] = pts[:, :3].T  # one transposing copy to float64 rows (3x faster than three column casts)
    x, y, zc = xyz
    z = x * M[2, 0] + y * M[2, 1] + zc * M[2, 2] + t[2]  # camera z (elementwise: no BLAS, see _apply)
    front = z > 0
    x, y, zc = xyz[:, front]  # one compaction of the three rows
    z = z[front]
    off = 1.0 if one_based else 0.0
    col = np.floor((x * M[0, 0] + y * M[0, 1] + zc * M[0, 2] + t[0]) / z + 0.5) - off
    row = np.floor((x * M[1, 0] + y * M[1, 1] + zc * M[1, 2] + t[1]) / z + 0.5) - off
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    return row[inside].astype(np.int64), col[inside].astype(np.int64), z[inside]


def project_to_depth(
    points_cam: np.ndarray, K: np.ndarray, height: int, width: int, *, one_based: bool = True
) -> np.ndarray:
    """Sparse (H,W) float32 depth image (camera z, metres, 0 = no return) of (P,3) points.

    ``K`` is (3,3) for camera-frame points or (3,4) ``P`` (see :func:`project_points`). Points with camera
    z <= 0 (behind the camera, not "velodyne x < 0") and points outside the image are dropped; where several
    points share a pixel the nearest wins. ``one_based=True``: KITTI/monodepth2 pixel convention (column
    ``floor(u+0.5) - 1``); ``False``: pixel-centre convention (column ``floor(u+0.5)``). Linear index
    ``r * W + c`` (not monodepth2's ``sub2ind`` quirk ``r * (W-1) + c - 1``).
    """
    row, col, z = _source_pixels(points_cam, K, height, width, one_based)
    return nearest_scatter(row * int(width) + col, z, int(height) * int(width)).reshape(height, width)


def project_to_resized_depth(
    points_cam: np.ndarray,
    K: np.ndarray,
    height: int,
    width: int,
    out_height: int,
    out_width: int,
    *,
    one_based: bool = True,
) -> np.ndarray:
    """``resize_sparse_depth(project_to_depth(points, K, height, width), out_width, out_height)`` in one
    scatter (the nearest of a pixel's nearest points is the nearest of all its points), float32."""
    row, col, z = _source_pixels(points_cam, K, height, width, one_based)
    rr, cc = map_pixel_index(row, height, out_height), map_pixel_index(col, width, out_width)
    out = nearest_scatter(rr * int(out_width) + cc, z, int(out_height) * int(out_width))
    return out.reshape(out_height, out_width)
