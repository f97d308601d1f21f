"""LIDAR points -> sparse depth images, and carrying them (and K) to another resolution. Pure numpy.

Pixel conventions (see ``docs/conventions.md``):

- *KITTI / monodepth2* (``one_based=True``, used at the source resolution): a point whose projection
  through KITTI's ``P_rect`` is ``(u, v)`` lands in the pixel with column ``floor(u + 0.5) - 1`` and row
  ``floor(v + 0.5) - 1`` (monodepth2's ``round(u) - 1``, "to match the KITTI MATLAB code"), i.e. KITTI's
  ``P_rect`` puts the centre of 0-based pixel ``c`` at ``u = c + 1``.
- *Pixel centre* (``one_based=False``, OpenCV, the trainer's back-projection grid and every stored ``K``):
  the centre of 0-based pixel ``c`` is at ``u = c``; a point lands in column ``floor(u + 0.5)``.
  :func:`one_based_to_centre` converts a KITTI matrix: ``cx - 1``, ``cy - 1``.

Resolution change (``cv2.resize(..., INTER_AREA)``, :func:`resize_sparse_depth`, :func:`scale_intrinsics`
all agree): pixel-centre coordinates map as ``x' = (x + 0.5) * s - 0.5`` with ``s = out / in``. A source
pixel ``c`` goes to the output pixel containing its centre: ``c' = floor((c + 0.5) * s)`` computed exactly
in integers as ``((2c + 1) * out) // (2 * in)`` (:func:`map_pixel_index`). Several source returns falling in
one output pixel: the nearest (smallest depth) wins, as at the source.

Depth is always camera z (metres), 0 means no return.
"""

from __future__ import annotations

import numpy as np

from selfodom_data.shards import scale_intrinsics  # noqa: F401  (the contract's K rule, re-exported here)


def _nearest_scatter(lin: np.ndarray, depth: np.ndarray, size: int) -> np.ndarray:
    """Flat float32 image of ``size`` pixels with the smallest depth per linear index, 0 elsewhere."""
    out = np.full(size, np.inf, dtype=np.float32)
    np.minimum.at(out, lin, depth.astype(np.float32))  # float32 rounding is monotonic: min commutes with it
    out[np.isinf(out)] = 0.0
    return out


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


def _source_pixels(points_cam: np.ndarray, K: np.ndarray, height: int, width: int,
                   one_based: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns (int64) and camera z of the points that land inside the (height, width) image."""
    pts = np.asarray(points_cam)
    M = np.asarray(K, dtype=np.float64)
    if M.shape not in ((3, 3), (3, 4)):
        raise ValueError(f"projection matrix must be (3,3) or (3,4), got {M.shape}")
    t = M[:, 3] if M.shape[1] == 4 else np.zeros(3)
    x, y, zc = (pts[:, i].astype(np.float64) for i in range(3))
    z = x * M[2, 0] + y * M[2, 1] + zc * M[2, 2] + t[2]  # camera z (elementwise: no BLAS, see _apply)
    front = z > 0
    x, y, zc, z = x[front], y[front], zc[front], z[front]
    off = 1.0 if one_based else 0.0
    col = np.floor((x * M[0, 0] + y * M[0, 1] + zc * M[0, 2] + t[0]) / z + 0.5) - off
    row = np.floor((x * M[1, 0] + y * M[1, 1] + zc * M[1, 2] + t[1]) / z + 0.5) - off
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    return row[inside].astype(np.int64), col[inside].astype(np.int64), z[inside]


def project_to_depth(points_cam: np.ndarray, K: np.ndarray, height: int, width: int, *,
                     one_based: bool = True) -> np.ndarray:
    """Sparse (H,W) float32 depth image (camera z, metres, 0 = no return) of (P,3) points.

    ``K`` is (3,3) for camera-frame points or (3,4) ``P`` (see :func:`project_points`). Points with camera
    z <= 0 (behind the camera, not "velodyne x < 0") and points outside the image are dropped; where several
    points share a pixel the nearest wins. ``one_based=True``: KITTI/monodepth2 pixel convention (column
    ``floor(u+0.5) - 1``); ``False``: pixel-centre convention (column ``floor(u+0.5)``). Linear index
    ``r * W + c`` (not monodepth2's ``sub2ind`` quirk ``r * (W-1) + c - 1``).
    """
    row, col, z = _source_pixels(points_cam, K, height, width, one_based)
    return _nearest_scatter(row * int(width) + col, z, int(height) * int(width)).reshape(height, width)


def project_to_resized_depth(points_cam: np.ndarray, K: np.ndarray, height: int, width: int,
                             out_height: int, out_width: int, *, one_based: bool = True) -> np.ndarray:
    """``resize_sparse_depth(project_to_depth(points, K, height, width), out_width, out_height)`` in one
    scatter (the nearest of a pixel's nearest points is the nearest of all its points), float32."""
    row, col, z = _source_pixels(points_cam, K, height, width, one_based)
    rr, cc = map_pixel_index(row, height, out_height), map_pixel_index(col, width, out_width)
    out = _nearest_scatter(rr * int(out_width) + cc, z, int(out_height) * int(out_width))
    return out.reshape(out_height, out_width)


def map_pixel_index(index: np.ndarray | int, n_in: int, n_out: int) -> np.ndarray:
    """Output pixel holding the centre of source pixel ``index`` when ``n_in`` pixels become ``n_out``.

    ``floor((index + 0.5) * n_out / n_in)``, computed exactly in integers (ties go right).
    """
    i = np.asarray(index, dtype=np.int64)
    return ((2 * i + 1) * int(n_out)) // (2 * int(n_in))


def resize_sparse_depth(depth: np.ndarray, out_width: int, out_height: int) -> np.ndarray:
    """Carry a sparse (H,W) depth image to (out_height, out_width), float32, consistent with K' =
    ``scale_intrinsics(K, out_width / W, out_height / H)`` and with ``cv2.resize`` of the image.

    Each source return moves to the output pixel containing its source pixel centre
    (:func:`map_pixel_index`); the nearest return wins; 0 = no return. Depth values are unchanged.
    """
    d = np.asarray(depth)
    H, W = d.shape
    r, c = np.nonzero(d > 0)
    rr = map_pixel_index(r, H, out_height)
    cc = map_pixel_index(c, W, out_width)
    lin = rr * int(out_width) + cc
    vals = d[r, c].astype(np.float32)
    return _nearest_scatter(lin, vals, int(out_height) * int(out_width)).reshape(out_height, out_width)


def one_based_to_centre(K: np.ndarray) -> np.ndarray:
    """KITTI/monodepth2 (pixel c centred at u = c + 1) -> pixel-centre convention: ``cx - 1, cy - 1``.

    Works on (3,3) K and (3,4) P (left-multiplies by a pixel shift).
    """
    M = np.asarray(K, dtype=np.float64)
    S = np.array([[1.0, 0.0, -1.0], [0.0, 1.0, -1.0], [0.0, 0.0, 1.0]])
    return S @ M
