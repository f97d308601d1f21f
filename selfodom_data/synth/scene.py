"""Procedural textured 3D world (open3d ``RaycastingScene``) and an analytic vehicle trajectory.

Frames and units (metres, seconds, radians):

- world: x east, y north, z up (ENU); the ground is the plane z = 0.
- body (IMU / OXTS): x forward, y left, z up.  ``Trajectory.pose(t)`` = ``T_world_body``.
- camera: x right, y down, z forward (pinhole, pixel centres at integer pixel coordinates: the centre of
  column u, row v projects to ``K @ [x, y, z] / z = (u, v, 1)``).
- velodyne: x forward, y left, z up.

Everything is deterministic from the seed.  Colour is a pure function of the world hit point (albedo)
times a Lambertian term of the surface normal with a fixed sun, so a surface point has the same colour
from every viewpoint (brightness constancy holds exactly, up to uint8 rounding and anti-aliasing fade).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from selfodom_data.geometry import rot_z

GRAVITY = 9.81
"""Gravity magnitude (m/s^2) used for the specific force; world gravity vector is (0, 0, -GRAVITY)."""

# object kinds
GROUND, BUILDING, POLE, SPHERE, CAR, LAMP, SKY = 0, 1, 2, 3, 4, 5, -1
KIND_NAMES = {
    GROUND: "ground",
    BUILDING: "building",
    POLE: "pole",
    SPHERE: "sphere",
    CAR: "car",
    LAMP: "lamp",
    SKY: "sky",
}

HDL64_ELEVATION_DEG = (2.0, -24.8)
"""Elevation range (deg) of the 64 beams, top to bottom, like a Velodyne HDL-64E."""

_SUN = np.array([0.45, 0.25, 0.86]) / np.linalg.norm([0.45, 0.25, 0.86])
_SUN32 = _SUN.astype(np.float32)


# ----------------------------------------------------------------------------------------- rotations
def rot_zyx(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (the OXTS / pykitti convention), shape (..., 3, 3), in closed form.

    The trajectory's analytic rotation (its derivatives are analytic too); equal to
    ``geometry.rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)`` to 1 ulp."""
    yaw, pitch, roll = np.broadcast_arrays(
        np.asarray(yaw, float), np.asarray(pitch, float), np.asarray(roll, float)
    )
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    R = np.empty(yaw.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def _apply(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rows of v (Q,3) times M^T (3,3), i.e. M @ v_i, without BLAS (whose threads stall on busy CPUs)."""
    M = np.asarray(M, v.dtype)
    out = np.empty_like(v)
    for r in range(3):
        out[:, r] = v[:, 0] * M[r, 0] + v[:, 1] * M[r, 1] + v[:, 2] * M[r, 2]
    return out


# ----------------------------------------------------------------------------------------- trajectory
class Trajectory:
    """Smooth closed-form car motion; every derivative is analytic.

    In a road frame (the world rotated by ``yaw0`` about z) the body moves with
    ``x_r(t) = v0 t - (a_v/w_v)(cos(w_v t + p_v) - cos p_v)`` (forward speed ``v0 + a_v sin(w_v t + p_v)``),
    ``y_r(t) = A (1 - cos(w_y t))`` (a gentle curve), height ``z(t) = h0 + a_z sin(w_z t + p_z)``.
    Heading = yaw0 + direction of the horizontal velocity; pitch and roll are small sinusoids.
    Rotation ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (OXTS convention: roll + = left side up, pitch + = front
    down, yaw 0 = east, counter-clockwise).  At t = 0 the body is above the world origin (x = y = 0).
    """

    def __init__(
        self, seed: int = 0, *, speed: float | None = None, yaw0: float | None = None, height: float = 0.93
    ):
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7919]))
        self.seed = int(seed)
        self.v0 = float(speed) if speed is not None else float(rng.uniform(6.5, 9.0))
        self.a_v = float(rng.uniform(0.3, 0.8))
        self.w_v = float(rng.uniform(0.25, 0.6))
        self.p_v = float(rng.uniform(0, 2 * np.pi))
        self.A = float(rng.choice([-1.0, 1.0]) * rng.uniform(15.0, 30.0))
        self.w_y = float(rng.uniform(0.08, 0.14))
        self.h0 = float(height)
        self.a_z = float(rng.uniform(0.008, 0.02))
        self.w_z = float(2 * np.pi * rng.uniform(0.6, 1.2))
        self.p_z = float(rng.uniform(0, 2 * np.pi))
        self.a_p = float(rng.uniform(0.005, 0.015))
        self.w_p = float(2 * np.pi * rng.uniform(0.3, 0.8))
        self.p_p = float(rng.uniform(0, 2 * np.pi))
        self.a_r = float(rng.uniform(0.004, 0.012))
        self.w_r = float(2 * np.pi * rng.uniform(0.2, 0.6))
        self.p_r = float(rng.uniform(0, 2 * np.pi))
        self.yaw0 = float(yaw0) if yaw0 is not None else float(rng.uniform(-np.pi, np.pi))

    # -- road frame (x_r forward along the road, y_r left), derivatives 0..2
    def road_xy(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """(x_r, y_r, dx_r, dy_r, ddx_r, ddy_r) in the road frame (m, m/s, m/s^2)."""
        t = np.asarray(t, float)
        ph = self.w_v * t + self.p_v
        x = self.v0 * t - (self.a_v / self.w_v) * (np.cos(ph) - np.cos(self.p_v))
        dx = self.v0 + self.a_v * np.sin(ph)
        ddx = self.a_v * self.w_v * np.cos(ph)
        wy = self.w_y * t
        y = self.A * (1.0 - np.cos(wy))
        dy = self.A * self.w_y * np.sin(wy)
        ddy = self.A * self.w_y**2 * np.cos(wy)
        return x, y, dx, dy, ddx, ddy

    varied = False  # the road stays within 90 degrees of its start (make_world interpolates along x_r)

    def heading(self, t: np.ndarray) -> np.ndarray:
        """Road-frame heading (rad) of the motion: the direction of the horizontal velocity."""
        _, _, dx, dy, _, _ = self.road_xy(t)
        return np.arctan2(dy, dx)

    def _z(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        ph = self.w_z * t + self.p_z
        return (
            self.h0 + self.a_z * np.sin(ph),
            self.a_z * self.w_z * np.cos(ph),
            -self.a_z * self.w_z**2 * np.sin(ph),
        )

    def _lift(self, vx: np.ndarray, vy: np.ndarray, vz: np.ndarray) -> np.ndarray:
        c, s = np.cos(self.yaw0), np.sin(self.yaw0)
        return np.stack([c * vx - s * vy, s * vx + c * vy, vz], axis=-1)

    def position(self, t: np.ndarray) -> np.ndarray:
        """Body origin in the world (..., 3) metres."""
        t = np.asarray(t, float)
        x, y, *_ = self.road_xy(t)
        return self._lift(x, y, self._z(t)[0])

    def velocity(self, t: np.ndarray) -> np.ndarray:
        """World-frame velocity (..., 3) m/s."""
        t = np.asarray(t, float)
        _, _, dx, dy, _, _ = self.road_xy(t)
        return self._lift(dx, dy, self._z(t)[1])

    def acceleration(self, t: np.ndarray) -> np.ndarray:
        """World-frame acceleration (..., 3) m/s^2 (gravity not included)."""
        t = np.asarray(t, float)
        *_, ddx, ddy = self.road_xy(t)
        return self._lift(ddx, ddy, self._z(t)[2])

    def euler(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(roll, pitch, yaw) radians, yaw wrapped to (-pi, pi]."""
        t = np.asarray(t, float)
        _, _, dx, dy, _, _ = self.road_xy(t)
        yaw = self.yaw0 + np.arctan2(dy, dx)
        yaw = np.arctan2(np.sin(yaw), np.cos(yaw))
        roll = self.a_r * np.sin(self.w_r * t + self.p_r)
        pitch = self.a_p * np.sin(self.w_p * t + self.p_p)
        return roll, pitch, yaw

    def euler_rates(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(d roll/dt, d pitch/dt, d yaw/dt) rad/s, analytic."""
        t = np.asarray(t, float)
        _, _, dx, dy, ddx, ddy = self.road_xy(t)
        dyaw = (dx * ddy - dy * ddx) / (dx * dx + dy * dy)
        droll = self.a_r * self.w_r * np.cos(self.w_r * t + self.p_r)
        dpitch = self.a_p * self.w_p * np.cos(self.w_p * t + self.p_p)
        return droll, dpitch, dyaw

    def rotation(self, t: np.ndarray) -> np.ndarray:
        """R_world_body (..., 3, 3)."""
        roll, pitch, yaw = self.euler(t)
        return rot_zyx(yaw, pitch, roll)

    def pose(self, t: float | np.ndarray) -> np.ndarray:
        """T_world_body: (4, 4) for a scalar t, (M, 4, 4) for an array of times (s)."""
        t = np.asarray(t, float)
        T = np.zeros(t.shape + (4, 4))
        T[..., :3, :3] = self.rotation(t)
        T[..., :3, 3] = self.position(t)
        T[..., 3, 3] = 1.0
        return T

    def angular_velocity(self, t: np.ndarray) -> np.ndarray:
        """Body-frame angular rate (..., 3) rad/s: omega with R^T dR/dt = [omega]_x (ZYX Euler kinematics)."""
        roll, pitch, _ = self.euler(t)
        dr, dp, dyw = self.euler_rates(t)
        sr, cr, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch)
        return np.stack([dr - dyw * sp, dp * cr + dyw * sr * cp, -dp * sr + dyw * cr * cp], axis=-1)

    def specific_force(self, t: np.ndarray) -> np.ndarray:
        """Accelerometer reading (..., 3) m/s^2, body frame: R^T (a_world - g_world), g = (0, 0, -9.81)."""
        a = self.acceleration(t)
        a = a + np.array([0.0, 0.0, GRAVITY])
        return np.einsum("...ji,...j->...i", self.rotation(t), a)

    def imu(self, t: np.ndarray) -> np.ndarray:
        """Exact IMU readings (M, 6): ax, ay, az (m/s^2, gravity included), wx, wy, wz (rad/s), body frame."""
        t = np.atleast_1d(np.asarray(t, float))
        return np.concatenate([self.specific_force(t), self.angular_velocity(t)], axis=-1)


# ----------------------------------------------------------------------------------------- meshes
def _box(
    center: np.ndarray, size: np.ndarray | tuple[float, float, float], yaw: float
) -> tuple[np.ndarray, np.ndarray]:
    sx, sy, sz = np.asarray(size, float) / 2
    v = np.array([[x, y, z] for z in (-sz, sz) for y in (-sy, sy) for x in (-sx, sx)])
    v = v @ rot_z(yaw).T + center
    f = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ]
    )
    return v, f


def _cylinder(base: np.ndarray, radius: float, height: float, n: int = 16) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)], 1)
    v = np.concatenate([ring, ring + [0, 0, height], [[0, 0, 0], [0, 0, height]]]) + base
    i = np.arange(n)
    j = (i + 1) % n
    f = np.concatenate(
        [
            np.stack([i, j, n + j], 1),
            np.stack([i, n + j, n + i], 1),
            np.stack([np.full(n, 2 * n), j, i], 1),
            np.stack([np.full(n, 2 * n + 1), n + i, n + j], 1),
        ]
    )
    return v, f


@functools.lru_cache(maxsize=8)
def _unit_sphere(n_lat: int, n_lon: int) -> tuple[np.ndarray, np.ndarray]:
    th = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    v = np.concatenate([[[0, 0, 1]], v, [[0, 0, -1]]])
    faces = []
    L = n_lat - 1
    for k in range(n_lon):
        k2 = (k + 1) % n_lon
        faces.append([0, 1 + k, 1 + k2])
        faces.append([1 + L * n_lon, 1 + (L - 1) * n_lon + k2, 1 + (L - 1) * n_lon + k])
        for r in range(L - 1):
            a, b = 1 + r * n_lon + k, 1 + r * n_lon + k2
            c, d = a + n_lon, b + n_lon
            faces += [[a, c, d], [a, d, b]]
    return v, np.array(faces)


def _sphere(
    center: np.ndarray, radius: float, n_lat: int = 14, n_lon: int = 28
) -> tuple[np.ndarray, np.ndarray]:
    v, f = _unit_sphere(n_lat, n_lon)
    return v * radius + center, f


@dataclass
class RayHits:
    """Full result of ``World.raycast_full`` for P rays (misses: t = inf, kind = SKY, object = -1)."""

    t_hit: np.ndarray  # (P,) float64, ray parameter: hit = origin + t * dir (metres for unit dirs)
    rgb: np.ndarray  # (P, 3) float32 in [0, 1] (sky colour on misses)
    reflectance: np.ndarray  # (P,) float32 in [0, 1] (0 on misses)
    kind: np.ndarray  # (P,) int8 object kind (GROUND, BUILDING, ..., SKY = -1)
    object_id: np.ndarray  # (P,) int32 (0 = ground, -1 = sky)
    normal: np.ndarray  # (P, 3) float32 world-frame unit normal facing the ray (0 on misses)
    origins: np.ndarray  # (P, 3) or (1, 3) ray origins as given
    dirs: np.ndarray  # (P, 3) ray directions as given

    @property
    def point(self) -> np.ndarray:
        """(P, 3) float64 world hit points (nan on misses)."""
        t = np.where(np.isfinite(self.t_hit), self.t_hit, np.nan)
        return self.origins + t[:, None] * np.asarray(self.dirs, np.float64)


class World:
    """A static textured world; build with ``make_world``."""

    def __init__(
        self,
        seed: int,
        verts: np.ndarray,
        faces: np.ndarray,
        tri_obj: np.ndarray,
        obj: dict[str, np.ndarray],
        road: dict[str, Any],
        extent: float,
    ):
        import open3d as o3d

        self.seed = seed
        self.obj = dict(obj)
        for key in ("center", "yaw", "size", "offset"):
            self.obj[key + "32"] = np.asarray(obj[key], np.float32)
        self.obj["offset"] = self.obj["offset32"]
        self.road = road
        self.tri_obj = tri_obj.astype(np.int32)
        self._scene = o3d.t.geometry.RaycastingScene()
        e = extent
        gv = np.array([[-e, -e, 0], [e, -e, 0], [e, e, 0], [-e, e, 0]], np.float32) + np.array(
            [road["center"][0], road["center"][1], 0], np.float32
        )
        gf = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)
        T: Any = o3d.core.Tensor  # open3d's stubs list no numpy-array overload of Tensor(); it takes one
        self._gid_ground = self._scene.add_triangles(T(gv), T(gf))
        self._gid_objects = self._scene.add_triangles(T(verts.astype(np.float32)), T(faces.astype(np.uint32)))
        self.n_triangles = int(len(faces) + 2)
        rng = np.random.default_rng(np.random.SeedSequence([seed, 4242]))
        # texture waves per kind: wave vectors (NW,3) rad/m and colour weights (NW,3)
        self._waves: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        for kind in (GROUND, BUILDING, POLE, SPHERE, CAR):
            nw = 5
            d = rng.normal(size=(nw, 3))
            if kind == GROUND:
                d[:, 2] = 0.0
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            lam = np.exp(rng.uniform(np.log(0.12), np.log(5.0), nw))
            k = d * (2 * np.pi / lam)[:, None]
            w = rng.uniform(-1, 1, (nw, 3)) * 0.04 + rng.uniform(0.06, 0.16, (nw, 1)) * rng.choice(
                [-1, 1], (nw, 1)
            )
            self._waves[kind] = (
                k.astype(np.float32),
                w.astype(np.float32),
                (np.linalg.norm(k, axis=1) / np.pi).astype(np.float32),
            )
        self._ray_cache: dict[tuple, np.ndarray] = {}
        self._lidar_cache: dict[tuple, np.ndarray] = {}

    # ------------------------------------------------------------------ ray casting
    def raycast_full(
        self, origins: np.ndarray, dirs: np.ndarray, *, pixel_angle: float = 0.0, with_rgb: bool = True
    ) -> RayHits:
        """Cast P rays (world frame). ``pixel_angle`` (rad) fades texture finer than the ray footprint;
        ``with_rgb=False`` skips the colour (``rgb`` is then all zero) for speed."""
        import open3d as o3d

        origins = np.asarray(origins, np.float64).reshape(-1, 3)
        dirs = np.asarray(dirs).reshape(-1, 3)
        P = len(dirs)
        rays = np.empty((P, 6), np.float32)
        rays[:, :3] = origins
        rays[:, 3:] = dirs
        tensor: Any = o3d.core.Tensor  # see __init__
        ans = self._scene.cast_rays(tensor(rays))
        t32 = ans["t_hit"].numpy()
        hit_idx = np.flatnonzero(np.isfinite(t32))
        gid = ans["geometry_ids"].numpy()[hit_idx]
        pid = ans["primitive_ids"].numpy()[hit_idx]
        fn = ans["primitive_normals"].numpy()[hit_idx]
        oh = np.where(gid == self._gid_objects, self.tri_obj[np.minimum(pid, len(self.tri_obj) - 1)], 0)
        objid = np.full(P, -1, np.int32)
        objid[hit_idx] = oh
        kh = self.obj["kind"][oh]
        kind = np.full(P, SKY, np.int8)
        kind[hit_idx] = kh

        rgb = np.zeros((P, 3), np.float32)
        refl = np.zeros(P, np.float32)
        normal = np.zeros((P, 3), np.float32)
        miss = np.ones(P, bool)
        miss[hit_idx] = False
        if with_rgb and miss.any():
            rgb[miss] = self.sky(dirs[miss])
        if len(hit_idx):
            o = (origins[hit_idx] if len(origins) == P else origins).astype(np.float32)
            d = rays[hit_idx, 3:]
            th = t32[hit_idx]
            p = o + th[:, None] * d
            dn = np.sqrt(np.einsum("ij,ij->i", d, d))
            d /= dn[:, None]
            self._shade(
                hit_idx,
                p,
                d,
                fn,
                oh,
                kh,
                th * dn * np.float32(pixel_angle),
                rgb if with_rgb else None,
                refl,
                normal,
            )
        return RayHits(t32.astype(np.float64), rgb, refl, kind, objid, normal, origins, dirs)

    def raycast(
        self, origins: np.ndarray, dirs: np.ndarray, *, pixel_angle: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cast P rays: origins (P,3) or (3,), dirs (P,3) world frame.

        Returns ``(t_hit (P,) float64, rgb (P,3) float32 in [0,1])``: hit point = origin + t_hit * dir
        (metres when dirs are unit vectors), ``inf`` and the sky colour on a miss.  See ``raycast_full``
        for reflectance, object kinds, normals and hit points.
        """
        h = self.raycast_full(origins, dirs, pixel_angle=pixel_angle)
        return h.t_hit, h.rgb

    # ------------------------------------------------------------------ appearance
    @staticmethod
    def sky(dirs: np.ndarray) -> np.ndarray:
        """Sky colour (P,3) float32 for world directions: a smooth horizon-to-zenith gradient."""
        d = np.asarray(dirs, np.float64)
        el = d[:, 2] / np.linalg.norm(d, axis=1)
        a = np.clip(el * 2.5, 0.0, 1.0)[:, None]
        az = np.arctan2(d[:, 1], d[:, 0])
        band = (0.03 * np.sin(3 * az) * (1 - a[:, 0]))[:, None]
        rgb = (1 - a) * np.array([0.80, 0.86, 0.93]) + a * np.array([0.38, 0.56, 0.85]) + band
        return rgb.astype(np.float32)

    def _shade(
        self,
        idx: np.ndarray,
        p: np.ndarray,
        d: np.ndarray,
        fn: np.ndarray,
        objid: np.ndarray,
        kind: np.ndarray,
        footprint: np.ndarray,
        rgb_out: np.ndarray | None,
        refl_out: np.ndarray,
        normal_out: np.ndarray,
    ) -> None:
        """Colour, reflectance and ray-facing normal of Q hits (p world points, d unit ray dirs, float32),
        written into ``*_out[idx]``."""
        ob = self.obj
        for k in (GROUND, BUILDING, POLE, SPHERE, CAR, LAMP):
            sel = np.flatnonzero(kind == k)
            if len(sel) == 0:
                continue
            ps, ds, ns, oid, fp = p[sel], d[sel], fn[sel], objid[sel], footprint[sel]
            albedo = ob["color"][oid]  # float32 (q,3)
            if k in (SPHERE, LAMP):  # smooth normals
                q = ps - ob["center32"][oid]
                ns = q / np.linalg.norm(q, axis=1, keepdims=True)
            elif k == POLE:
                q = ps - ob["center32"][oid]
                q[:, 2] = 0.0
                side = np.abs(ns[:, 2]) < 0.9
                q /= np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-9)
                ns = np.where(side[:, None], q, ns)
            cosi = np.einsum("ij,ij->i", ns, ds)
            ns = ns * np.where(cosi > 0, np.float32(-1), np.float32(1))[:, None]
            cosi = np.abs(cosi)
            if k == GROUND:
                albedo = self._ground_pattern(ps, albedo)
            elif k == BUILDING:
                q = ps - ob["center32"][oid]
                yaw = ob["yaw32"][oid]
                c, sn = np.cos(yaw), np.sin(yaw)
                u = np.mod((c - sn) * q[:, 0] + (sn + c) * q[:, 1], 2.4)  # lx + ly: facade coordinate
                zz = np.mod(ps[:, 2] - 0.6, 3.0)
                win = (
                    (u > 0.55)
                    & (u < 1.75)
                    & (zz > 0.9)
                    & (zz < 2.1)
                    & (np.abs(ns[:, 2]) < 0.5)
                    & (ps[:, 2] < ob["size32"][oid, 2] - 0.5)
                )
                albedo[win] = albedo[win] * 0.25 + np.array([0.10, 0.14, 0.22], np.float32)
            elif k == POLE:
                stripe = np.mod(np.floor(ps[:, 2] / 0.4), 2) == 0
                albedo *= np.where(stripe, np.float32(1.0), np.float32(0.7))[:, None]
            elif k == CAR:
                q = ps - ob["center32"][oid]
                glass = (q[:, 2] > 0.15) & (np.abs(ns[:, 2]) < 0.6)
                albedo[glass] = albedo[glass] * 0.3 + 0.08
            np.clip(albedo, 0.0, 1.0, out=albedo)
            gi = idx[sel]
            # reflectance: pattern albedo (no texture waves) and incidence angle
            refl_out[gi] = np.clip(0.04 + 0.75 * albedo.mean(1) * (0.35 + 0.65 * cosi), 0.0, 1.0)
            normal_out[gi] = ns
            if rgb_out is None:
                continue
            if k == LAMP:
                rgb_out[gi] = np.array([1.0, 0.96, 0.85], np.float32)
                continue
            if k in self._waves:  # multi-scale texture (colour only)
                kv, wv, kn = self._waves[k]
                pf = ps if k == GROUND else ps + ob["offset"][oid]
                fpc = fp / np.maximum(cosi, np.float32(0.15))  # footprint grows as 1/cos(incidence)
                mod = np.ones_like(albedo)
                for j in range(len(kv)):
                    arg = pf[:, 0] * kv[j, 0] + pf[:, 1] * kv[j, 1]
                    if kv[j, 2] != 0:
                        arg += pf[:, 2] * kv[j, 2]
                    # fade a wave once the footprint exceeds ~half its wavelength (anti-aliasing)
                    amp = np.sin(arg) * np.clip(np.float32(1.5) - fpc * kn[j], np.float32(0), np.float32(1))
                    mod += amp[:, None] * wv[j]
                albedo *= mod
            sun = ns[:, 0] * _SUN32[0] + ns[:, 1] * _SUN32[1] + ns[:, 2] * _SUN32[2]
            shade = 0.5 + 0.5 * np.clip(sun, 0.0, 1.0)
            rgb_out[gi] = np.clip(albedo * shade[:, None], 0.0, 1.0)

    def road_coords(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(arc length s, signed lateral offset from the road centre line) for world points (P,3), metres."""
        r = self.road
        c, s_ = np.cos(-r["yaw0"]), np.sin(-r["yaw0"])
        xr = c * p[:, 0] - s_ * p[:, 1]
        yr = s_ * p[:, 0] + c * p[:, 1]
        if "polyline" in r:  # a road that turns: the nearest point of the centre line
            return r["polyline"].coords(xr, yr)
        yc = np.interp(xr, r["x"], r["y"])
        th = np.interp(xr, r["x"], r["theta"])
        s = np.interp(xr, r["x"], r["s"])
        return s, (yr - yc) * np.cos(th)

    _GROUND_BASE = np.array([[0.36, 0.36, 0.38], [0.62, 0.58, 0.53], [0.36, 0.46, 0.22]], np.float32) / 0.5

    def _ground_pattern(self, p: np.ndarray, albedo: np.ndarray) -> np.ndarray:
        """Road (asphalt, dashed centre line, edge lines), sidewalk, curb and grass by road coordinates."""
        s, lat = self.road_coords(p)
        al = np.abs(lat)
        cls = (al >= 3.6).astype(np.int8) + (al >= 6.0)
        out = albedo * self._GROUND_BASE[cls]
        paint = ((al < 0.08) & (np.mod(s, 9.0) < 3.0)) | ((al > 3.4) & (al < 3.55))
        out[paint] = 0.9
        curb = (al > 6.0) & (al < 6.25)
        out[curb] *= 0.6
        return out

    # ------------------------------------------------------------------ sensors
    def _cam_dirs(self, K: np.ndarray, width: int, height: int) -> np.ndarray:
        key = (tuple(np.round(np.asarray(K, float).ravel(), 12)), int(width), int(height))
        d = self._ray_cache.get(key)
        if d is None:
            u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
            pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1)
            d = pix @ np.linalg.inv(np.asarray(K, float)).T
            d = (d / d[:, 2:3]).astype(np.float32)  # camera z = 1: the ray parameter is the camera-z depth
            self._ray_cache = {key: d}
        return d

    def render_camera(
        self, T_world_cam: np.ndarray, K: np.ndarray, width: int, height: int, *, with_hits: bool = False
    ):
        """Pinhole render: rgb (H,W,3) uint8, depth (H,W) float32 camera-z metres (0 where sky).

        Pixel (u, v) is the ray through ``K^-1 (u, v, 1)`` (pixel centres at integer coordinates).
        ``with_hits=True`` also returns the ``RayHits`` (flattened, row-major).
        """
        T = np.asarray(T_world_cam, np.float64)
        dc = self._cam_dirs(K, width, height)
        dw = _apply(T[:3, :3], dc)
        h = self.raycast_full(T[:3, 3], dw, pixel_angle=1.0 / float(np.asarray(K)[0, 0]))
        depth = np.where(np.isfinite(h.t_hit), h.t_hit, 0.0).astype(np.float32).reshape(height, width)
        rgb = np.clip(h.rgb * 255.0 + 0.5, 0, 255).astype(np.uint8).reshape(height, width, 3)
        return (rgb, depth, h) if with_hits else (rgb, depth)

    @staticmethod
    def lidar_dirs(
        n_beams: int = 64, n_azimuth: int = 2048, elevation_deg: tuple[float, float] = HDL64_ELEVATION_DEG
    ) -> np.ndarray:
        """Unit ray directions (n_beams*n_azimuth, 3) in the velodyne frame, beam-major, top beam first."""
        el = np.deg2rad(np.linspace(elevation_deg[0], elevation_deg[1], n_beams))
        az = np.pi - 2 * np.pi * np.arange(n_azimuth) / n_azimuth
        E, A = np.meshgrid(el, az, indexing="ij")
        return np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)

    def render_lidar(
        self,
        T_world_velo: np.ndarray,
        n_beams: int = 64,
        n_azimuth: int = 2048,
        *,
        max_range: float = 120.0,
        min_range: float = 0.5,
    ) -> np.ndarray:
        """64-beam spinning LIDAR scan (instantaneous, no motion distortion): (P,4) float32 x, y, z (m,
        velodyne frame), reflectance in [0,1]; only returns with min_range <= range <= max_range."""
        T = np.asarray(T_world_velo, np.float64)
        key = ("lidar", n_beams, n_azimuth)
        if key not in self._lidar_cache:
            self._lidar_cache = {key: self.lidar_dirs(n_beams, n_azimuth).astype(np.float32)}
        dv = self._lidar_cache[key]
        h = self.raycast_full(T[:3, 3], _apply(T[:3, :3], dv), with_rgb=False)
        ok = np.flatnonzero((h.t_hit >= min_range) & (h.t_hit <= max_range))
        pts = np.empty((len(ok), 4), np.float32)
        pts[:, :3] = h.t_hit[ok, None].astype(np.float32) * dv[ok]
        pts[:, 3] = h.reflectance[ok]
        return pts


# ----------------------------------------------------------------------------------------- road
class RoadPolyline:
    """The centre line of a road that may turn by any angle (road frame, metres), resampled every
    ``spacing`` m of arc length, with a KD-tree for nearest-point queries."""

    CLEARANCE_M = 3.8  # no object footprint point nearer than this to the centre line (lanes: 3.6 m)

    def __init__(self, x: np.ndarray, y: np.ndarray, s: np.ndarray, spacing: float = 0.25):
        from scipy.spatial import cKDTree

        q = np.arange(float(s[0]), float(s[-1]) + 1e-9, spacing)
        self.s = q
        self.x, self.y = np.interp(q, s, x), np.interp(q, s, y)
        dx, dy = np.gradient(self.x), np.gradient(self.y)
        n = np.hypot(dx, dy) + 1e-12
        self.tx, self.ty = dx / n, dy / n
        self.tree = cKDTree(np.stack([self.x, self.y], 1))

    def coords(self, xr: np.ndarray, yr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(arc length, signed lateral offset, + = left) of road-frame points."""
        _, k = self.tree.query(np.stack([xr, yr], 1))
        ex, ey = xr - self.x[k], yr - self.y[k]
        along = ex * self.tx[k] + ey * self.ty[k]
        return self.s[k] + along, self.tx[k] * ey - self.ty[k] * ex

    def too_close(self, verts: np.ndarray, center: np.ndarray, R0: np.ndarray) -> bool:
        """Whether an object (world vertices, centre) has a footprint point within CLEARANCE_M of the road:
        its vertices, centre and the midpoints between the centre and each vertex, in the road frame."""
        pts = np.concatenate([verts, np.asarray(center)[None], 0.5 * (verts + np.asarray(center)[None])])
        pr = pts @ R0  # world -> road frame (R0 rotates road to world)
        d, _ = self.tree.query(pr[:, :2])
        return bool(d.min() < self.CLEARANCE_M)


# ----------------------------------------------------------------------------------------- world
def make_world(
    seed: int = 0, trajectory: Trajectory | None = None, t_range: tuple[float, float] = (-5.0, 90.0)
) -> World:
    """Build the world along ``trajectory`` (default ``Trajectory(seed)``) for times ``t_range`` (s).

    A ground plane (road with lane paint, sidewalks, grass), buildings (boxes with windows), parked cars
    (boxes), poles (cylinders, some with an emissive lamp sphere on top), bushes (spheres) and distant
    large blocks.  Nothing is closer than 4 m to the road centre line, which the trajectory follows.
    """
    traj = trajectory if trajectory is not None else Trajectory(seed)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 31337]))
    ts = np.arange(t_range[0], t_range[1] + 1e-9, 0.05)
    x, y, _, _, _, _ = traj.road_xy(ts)
    theta = traj.heading(ts)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    s0 = float(np.interp(0.0, ts, s))
    s = s - s0
    clear = None
    if traj.varied:  # standing still repeats s: keep strictly increasing samples for interpolation
        keep = np.concatenate([[True], np.diff(s) > 1e-6])
        x, y, theta, s = x[keep], y[keep], theta[keep], s[keep]
    road: dict[str, Any] = {"x": x, "y": y, "theta": theta, "s": s, "yaw0": traj.yaw0}
    R0 = rot_z(traj.yaw0)
    if traj.varied:
        road["polyline"] = clear = RoadPolyline(x, y, s)

    def at(sq: float, lat: float, h: float = 0.0) -> tuple[np.ndarray, float]:
        xq, yq, thq = np.interp(sq, s, x), np.interp(sq, s, y), np.interp(sq, s, theta)
        pr = np.array([xq - lat * np.sin(thq), yq + lat * np.cos(thq), h])
        return R0 @ pr, float(thq + traj.yaw0)

    V, F, TO = [], [], []
    kinds, centers, yaws, sizes, colors = [GROUND], [np.zeros(3)], [0.0], [np.zeros(3)], [np.full(3, 0.5)]
    nv = 0

    def add(kind: int, v: np.ndarray, f: np.ndarray, center: np.ndarray, yaw: float, size, color) -> None:
        nonlocal nv
        if clear is not None and clear.too_close(v, center, R0):
            return  # a turning road comes back past it: keep the road free
        oid = len(kinds)
        V.append(v)
        F.append(f + nv)
        TO.append(np.full(len(f), oid))
        nv += len(v)
        kinds.append(kind)
        centers.append(np.asarray(center, float))
        yaws.append(yaw)
        sizes.append(np.asarray(size, float))
        colors.append(np.asarray(color, float))

    s_lo, s_hi = float(s[0]) - 10.0, float(s[-1]) + 10.0
    for side in (1.0, -1.0):
        sq = s_lo + rng.uniform(0, 5)
        while sq < s_hi:
            r = rng.uniform()
            if r < 0.6:  # building
                L, D, Hh = rng.uniform(5, 14), rng.uniform(5, 12), rng.uniform(4, 16)
                lat = rng.uniform(7.0, 11.0) + D / 2
                c, yaw = at(sq + L / 2, side * lat, Hh / 2)
                col = rng.uniform(0.35, 0.85, 3)
                add(BUILDING, *_box(c, (L, D, Hh), yaw), c, yaw, (L, D, Hh), col)
                sq += L + rng.uniform(0.5, 6.0)
            elif r < 0.8:  # parked car
                L, D, Hh = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.95), rng.uniform(1.3, 1.7)
                lat = rng.uniform(4.3, 4.8) + D / 2
                c, yaw = at(sq + L / 2, side * lat, Hh / 2)
                col = rng.uniform(0.1, 0.95, 3)
                add(CAR, *_box(c, (L, D, Hh), yaw + rng.normal(0, 0.03)), c, yaw, (L, D, Hh), col)
                sq += L + rng.uniform(1.0, 4.0)
            else:  # bushes
                for _ in range(int(rng.integers(1, 4))):
                    rr = rng.uniform(0.5, 1.4)
                    c, _y = at(sq + rng.uniform(0, 3), side * (rng.uniform(6.3, 8.0) + rr), rr * 0.8)
                    add(
                        SPHERE,
                        *_sphere(c, rr),
                        c,
                        0.0,
                        (rr, rr, rr),
                        np.array([0.2, 0.45, 0.15]) + rng.uniform(-0.08, 0.12, 3),
                    )
                sq += rng.uniform(3.0, 8.0)
        # poles and lamps
        sq = s_lo + rng.uniform(0, 10)
        while sq < s_hi:
            rad, Hh = rng.uniform(0.08, 0.18), rng.uniform(3.0, 6.5)
            c, _y = at(sq, side * rng.uniform(4.1, 4.5))
            add(POLE, *_cylinder(c, rad, Hh), c, 0.0, (rad, rad, Hh), rng.uniform(0.3, 0.8, 3))
            if rng.uniform() < 0.5:
                cl = c + np.array([0, 0, Hh + 0.25])
                add(LAMP, *_sphere(cl, 0.25, 8, 12), cl, 0.0, (0.25, 0.25, 0.25), np.ones(3))
            sq += rng.uniform(12.0, 22.0)
        # distant blocks
        sq = s_lo + rng.uniform(0, 20)
        while sq < s_hi:
            L, D, Hh = rng.uniform(15, 40), rng.uniform(10, 30), rng.uniform(10, 35)
            c, yaw = at(sq, side * (rng.uniform(35.0, 80.0) + D / 2), Hh / 2)
            add(
                BUILDING,
                *_box(c, (L, D, Hh), yaw + rng.normal(0, 0.3)),
                c,
                yaw,
                (L, D, Hh),
                rng.uniform(0.3, 0.8, 3),
            )
            sq += L + rng.uniform(5.0, 30.0)

    obj: dict[str, np.ndarray] = {
        "kind": np.array(kinds, np.int8),
        "center": np.array(centers),
        "yaw": np.array(yaws),
        "size": np.array(sizes),
        "color": np.array(colors, np.float32),
        "offset": rng.uniform(-50, 50, (len(kinds), 3)).astype(np.float64),
    }
    obj["offset"][0] = 0.0
    verts, faces, tri_obj = np.concatenate(V), np.concatenate(F), np.concatenate(TO)
    ctr = R0 @ np.array([x.mean(), y.mean(), 0.0])
    road["center"] = ctr
    extent = float(np.abs(np.stack([x - x.mean(), y - y.mean()])).max() + 600.0)
    return World(int(seed), verts, faces, tri_obj, obj, road, extent)
