"""Synthetic KITTI raw drives in the exact on-disk layout, with exact ground truth.

``write_kitti_raw(out_root)`` writes ``out_root/2011_09_26/`` with the three calibration files (the real
2011_09_26 values; ``S_rect_0x``/``P_rect_0x`` scaled when the image size differs), one ``<drive>_sync``
per drive (``image_02`` PNGs, ``velodyne_points`` ``.bin`` scans, 10 Hz ``oxts``, all timestamp files) and
one ``<drive>_extract/oxts`` (100 Hz), rendered from ``selfodom_data.synth.scene``; plus
``out_root/synth_truth/<drive>.npz`` with the true poses, depth and IMU readings (keys in docs/synthetic.md).

Clock: every timestamp string is a whole number of nanoseconds; ``truth["timestamp"]`` is that string read
as UTC POSIX seconds, ``truth["time"]`` the same in trajectory time (0 at camera frame 0).
"""

from __future__ import annotations

import calendar
import datetime as dt
import io
import json
import shutil
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from selfodom_data.geometry import rigid
from selfodom_data.synth.imu_noise import IMU_NOISE, add_imu_noise
from selfodom_data.synth.motion import REGIMES, ProfileTrajectory
from selfodom_data.synth.scene import GRAVITY, Trajectory, make_world

DATE = "2011_09_26"
DEFAULT_DRIVES = ("2011_09_26_drive_9001", "2011_09_26_drive_9002")
FULL_WIDTH, FULL_HEIGHT = 1242, 375
CAMERA_PERIOD = 0.1036  # s, like the ~10.35 Hz KITTI camera trigger
CAMERA_JITTER = 0.0015  # s, uniform +- on every frame after the first
OXTS_PERIOD = 0.01  # s, 100 Hz extract OXTS
OXTS_JITTER = 0.0003  # s
EXTRACT_LEAD = 0.3  # s of extract OXTS before camera frame 0 (and after the last frame)
GAP_LENGTH = 0.25  # s of extract OXTS removed with gap=True
EARTH_RADIUS = 6378137.0  # m, pykitti's Mercator radius
EPOCH0 = "2011-09-26 13:02:25.964389445"  # drive 9001 frame 0; drive 90xx starts (xx-1) * 1000 s later
LAT0, LON0, ALT0 = 49.011, 8.4236, 113.0  # Karlsruhe-like origin of the world frame (world z = 0 is ALT0)


# columns ax ay az, then wx wy wz, of an OXTS packet (body frame; what the KITTI reader takes as the IMU)
IMU_COLUMNS = np.r_[11:14, 17:20]


class SynthKittiError(ValueError):
    """Bad arguments or an output that would overwrite existing data."""


# The real calibration of 2011_09_26 (byte-for-byte the values of the KITTI raw release files).
_CAM_TO_CAM: tuple[tuple[str, str], ...] = (
    ("calib_time", "09-Jan-2012 13:57:47"),
    ("corner_dist", "9.950000e-02"),
    ("S_00", "1.392000e+03 5.120000e+02"),
    (
        "K_00",
        "9.842439e+02 0.000000e+00 6.900000e+02 0.000000e+00 9.808141e+02 2.331966e+02 "
        "0.000000e+00 0.000000e+00 1.000000e+00",
    ),
    ("D_00", "-3.728755e-01 2.037299e-01 2.219027e-03 1.383707e-03 -7.233722e-02"),
    (
        "R_00",
        "1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 "
        "0.000000e+00 0.000000e+00 1.000000e+00",
    ),
    ("T_00", "2.573699e-16 -1.059758e-16 1.614870e-16"),
    ("S_rect_00", "1.242000e+03 3.750000e+02"),
    (
        "R_rect_00",
        "9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 "
        "7.402527e-03 4.351614e-03 9.999631e-01",
    ),
    (
        "P_rect_00",
        "7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 "
        "1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00",
    ),
    ("S_01", "1.392000e+03 5.120000e+02"),
    (
        "K_01",
        "9.895267e+02 0.000000e+00 7.020000e+02 0.000000e+00 9.878386e+02 2.455590e+02 "
        "0.000000e+00 0.000000e+00 1.000000e+00",
    ),
    ("D_01", "-3.644661e-01 1.790019e-01 1.148107e-03 -6.298563e-04 -5.314062e-02"),
    (
        "R_01",
        "9.993513e-01 1.860866e-02 -3.083487e-02 -1.887662e-02 9.997863e-01 -8.421873e-03 "
        "3.067156e-02 8.998467e-03 9.994890e-01",
    ),
    ("T_01", "-5.370000e-01 4.822061e-03 -1.252488e-02"),
    ("S_rect_01", "1.242000e+03 3.750000e+02"),
    (
        "R_rect_01",
        "9.996878e-01 -8.976826e-03 2.331651e-02 8.876121e-03 9.999508e-01 4.418952e-03 "
        "-2.335503e-02 -4.210612e-03 9.997184e-01",
    ),
    (
        "P_rect_01",
        "7.215377e+02 0.000000e+00 6.095593e+02 -3.875744e+02 0.000000e+00 7.215377e+02 "
        "1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00",
    ),
    ("S_02", "1.392000e+03 5.120000e+02"),
    (
        "K_02",
        "9.597910e+02 0.000000e+00 6.960217e+02 0.000000e+00 9.569251e+02 2.241806e+02 "
        "0.000000e+00 0.000000e+00 1.000000e+00",
    ),
    ("D_02", "-3.691481e-01 1.968681e-01 1.353473e-03 5.677587e-04 -6.770705e-02"),
    (
        "R_02",
        "9.999758e-01 -5.267463e-03 -4.552439e-03 5.251945e-03 9.999804e-01 -3.413835e-03 "
        "4.570332e-03 3.389843e-03 9.999838e-01",
    ),
    ("T_02", "5.956621e-02 2.900141e-04 2.577209e-03"),
    ("S_rect_02", "1.242000e+03 3.750000e+02"),
    (
        "R_rect_02",
        "9.998817e-01 1.511453e-02 -2.841595e-03 -1.511724e-02 9.998853e-01 -9.338510e-04 "
        "2.827154e-03 9.766976e-04 9.999955e-01",
    ),
    (
        "P_rect_02",
        "7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 "
        "1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03",
    ),
    ("S_03", "1.392000e+03 5.120000e+02"),
    (
        "K_03",
        "9.037596e+02 0.000000e+00 6.957519e+02 0.000000e+00 9.019653e+02 2.242509e+02 "
        "0.000000e+00 0.000000e+00 1.000000e+00",
    ),
    ("D_03", "-3.639558e-01 1.788651e-01 6.029694e-04 -3.922424e-04 -5.382460e-02"),
    (
        "R_03",
        "9.995599e-01 1.699522e-02 -2.431313e-02 -1.704422e-02 9.998531e-01 -1.809756e-03 "
        "2.427880e-02 2.223358e-03 9.997028e-01",
    ),
    ("T_03", "-4.731050e-01 5.551470e-03 -5.250882e-03"),
    ("S_rect_03", "1.242000e+03 3.750000e+02"),
    (
        "R_rect_03",
        "9.998321e-01 -7.193136e-03 1.685599e-02 7.232804e-03 9.999712e-01 -2.293585e-03 "
        "-1.683901e-02 2.415116e-03 9.998553e-01",
    ),
    (
        "P_rect_03",
        "7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 "
        "1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03",
    ),
)
_IMU_TO_VELO: tuple[tuple[str, str], ...] = (
    ("calib_time", "25-May-2012 16:47:16"),
    (
        "R",
        "9.999976e-01 7.553071e-04 -2.035826e-03 -7.854027e-04 9.998898e-01 -1.482298e-02 "
        "2.024406e-03 1.482454e-02 9.998881e-01",
    ),
    ("T", "-8.086759e-01 3.195559e-01 -7.997231e-01"),
)
_VELO_TO_CAM: tuple[tuple[str, str], ...] = (
    ("calib_time", "15-Mar-2012 11:37:16"),
    (
        "R",
        "7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 "
        "9.998621e-01 7.523790e-03 1.480755e-02",
    ),
    ("T", "-4.069766e-03 -7.631618e-02 -2.717806e-01"),
    ("delta_f", "0.000000e+00 0.000000e+00"),
    ("delta_c", "0.000000e+00 0.000000e+00"),
)
_DATAFORMAT = (
    "lat:   latitude of the oxts-unit (deg)",
    "lon:   longitude of the oxts-unit (deg)",
    "alt:   altitude of the oxts-unit (m)",
    "roll:  roll angle (rad),    0 = level, positive = left side up,      range: -pi   .. +pi",
    "pitch: pitch angle (rad),   0 = level, positive = front down,        range: -pi/2 .. +pi/2",
    "yaw:   heading (rad),       0 = east,  positive = counter clockwise, range: -pi   .. +pi",
    "vn:    velocity towards north (m/s)",
    "ve:    velocity towards east (m/s)",
    "vf:    forward velocity, i.e. parallel to earth-surface (m/s)",
    "vl:    leftward velocity, i.e. parallel to earth-surface (m/s)",
    "vu:    upward velocity, i.e. perpendicular to earth-surface (m/s)",
    "ax:    acceleration in x, i.e. in direction of vehicle front (m/s^2)",
    "ay:    acceleration in y, i.e. in direction of vehicle left (m/s^2)",
    "ay:    acceleration in z, i.e. in direction of vehicle top (m/s^2)",
    "af:    forward acceleration (m/s^2)",
    "al:    leftward acceleration (m/s^2)",
    "au:    upward acceleration (m/s^2)",
    "wx:    angular rate around x (rad/s)",
    "wy:    angular rate around y (rad/s)",
    "wz:    angular rate around z (rad/s)",
    "wf:    angular rate around forward axis (rad/s)",
    "wl:    angular rate around leftward axis (rad/s)",
    "wu:    angular rate around upward axis (rad/s)",
    "pos_accuracy:  velocity accuracy (north/east in m)",
    "vel_accuracy:  velocity accuracy (north/east in m/s)",
    "navstat:       navigation status (see navstat_to_string)",
    "numsats:       number of satellites tracked by primary GPS receiver",
    "posmode:       position mode of primary GPS receiver (see gps_mode_to_string)",
    "velmode:       velocity mode of primary GPS receiver (see gps_mode_to_string)",
    "orimode:       orientation mode of primary GPS receiver (see gps_mode_to_string)",
)


_OXTS_FIELDS = (
    "lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au wx wy wz wf wl wu "
    "pos_accuracy vel_accuracy navstat numsats posmode velmode orimode"
).split()


# ----------------------------------------------------------------------------------------- calibration
def _fmt(values: np.ndarray) -> str:
    return " ".join(f"{v:.6e}" for v in np.asarray(values, float).ravel())


def calib_texts(width: int = FULL_WIDTH, height: int = FULL_HEIGHT) -> dict[str, str]:
    """The three calibration files (name -> text) for rectified images of ``width`` x ``height``.

    At 1242x375 the text equals the real files. Otherwise ``S_rect_0x`` becomes (width, height) and row 0 /
    row 1 of every ``P_rect_0x`` are multiplied by width/1242 and height/375 (fx, cx, fx*tx scale with
    width; fy, cy, fy*ty with height; so pykitti's baseline P[0,3]/P[0,0] is unchanged).
    """
    sx, sy = width / FULL_WIDTH, height / FULL_HEIGHT
    lines = []
    for key, val in _CAM_TO_CAM:
        if (width, height) != (FULL_WIDTH, FULL_HEIGHT) and key.startswith("S_rect_"):
            val = _fmt(np.array([width, height]))
        elif (width, height) != (FULL_WIDTH, FULL_HEIGHT) and key.startswith("P_rect_"):
            P = np.array(val.split(), float).reshape(3, 4)
            P[0] *= sx
            P[1] *= sy
            val = _fmt(P)
        lines.append(f"{key}: {val}")
    return {
        "calib_cam_to_cam.txt": "\n".join(lines) + "\n",
        "calib_imu_to_velo.txt": "".join(f"{k}: {v}\n" for k, v in _IMU_TO_VELO),
        "calib_velo_to_cam.txt": "".join(f"{k}: {v}\n" for k, v in _VELO_TO_CAM),
    }


def parse_calib_text(text: str) -> dict[str, np.ndarray]:
    """``key: numbers`` lines -> arrays (non-numeric values such as calib_time are skipped), like pykitti."""
    out = {}
    for line in text.splitlines():
        if ":" not in line:
            continue
        key, val = line.split(":", 1)
        try:
            out[key] = np.array([float(x) for x in val.split()])
        except ValueError:
            pass
    return out


def kitti_calib(texts: dict[str, str]) -> dict[str, np.ndarray]:
    """pykitti's derived calibration from the file texts: ``T_velo_imu``, ``T_cam0_velo_unrect``,
    ``R_rect_00`` (4x4), ``P_rect_02`` (3x4), ``K_cam2``, ``T_cam2_velo`` = T2 R_rect_00 T_cam0_velo_unrect
    (T2 = x-translation P_rect_02[0,3]/P_rect_02[0,0]) and ``T_cam2_imu`` = T_cam2_velo T_velo_imu."""
    c2c = parse_calib_text(texts["calib_cam_to_cam.txt"])
    iv, vc = (
        parse_calib_text(texts["calib_imu_to_velo.txt"]),
        parse_calib_text(texts["calib_velo_to_cam.txt"]),
    )
    T_velo_imu, T_cam0_velo_unrect = rigid(iv["R"], iv["T"]), rigid(vc["R"], vc["T"])
    R_rect_00 = np.eye(4)
    R_rect_00[:3, :3] = c2c["R_rect_00"].reshape(3, 3)
    P_rect_02 = c2c["P_rect_02"].reshape(3, 4)
    T2 = np.eye(4)
    T2[0, 3] = P_rect_02[0, 3] / P_rect_02[0, 0]
    T_cam2_velo = T2 @ R_rect_00 @ T_cam0_velo_unrect
    return {
        "T_velo_imu": T_velo_imu,
        "T_cam0_velo_unrect": T_cam0_velo_unrect,
        "R_rect_00": R_rect_00,
        "P_rect_02": P_rect_02,
        "K_cam2": P_rect_02[:3, :3].copy(),
        "T_cam2_velo": T_cam2_velo,
        "T_cam2_imu": T_cam2_velo @ T_velo_imu,
    }


# ----------------------------------------------------------------------------------------- OXTS
def mercator_scale(lat0: float) -> float:
    """pykitti's Mercator scale cos(lat0) for the latitude (deg) of the first packet."""
    return float(np.cos(lat0 * np.pi / 180.0))


def mercator_forward(
    lat: np.ndarray | float, lon: np.ndarray | float, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """pykitti's projection: degrees -> (tx, ty) metres."""
    tx = scale * np.asarray(lon) * np.pi * EARTH_RADIUS / 180.0
    ty = scale * EARTH_RADIUS * np.log(np.tan((90.0 + np.asarray(lat)) * np.pi / 360.0))
    return tx, ty


def mercator_inverse(tx: np.ndarray, ty: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of ``mercator_forward``: (tx, ty) metres -> (lat, lon) degrees."""
    lon = np.asarray(tx) * 180.0 / (scale * np.pi * EARTH_RADIUS)
    lat = np.arctan(np.exp(np.asarray(ty) / (scale * EARTH_RADIUS))) * 360.0 / np.pi - 90.0
    return lat, lon


def oxts_records(traj: Trajectory, t: np.ndarray, origin: tuple[float, float, float]) -> np.ndarray:
    """(M, 30) OXTS values at trajectory times t (s). World (x east, y north, z up) metres map to
    lat/lon/alt by inverting pykitti's Mercator convention around ``origin`` = (lat0, lon0, alt0) of
    the world origin, so that pykitti's ``T_w_imu`` of packet i equals T_world_imu(t_i) with the
    translation of the first loaded packet subtracted (exact when that packet lies at world y = 0)."""
    t = np.asarray(t, float)
    lat0, lon0, alt0 = origin
    scale = mercator_scale(lat0)
    mx0, my0 = mercator_forward(lat0, lon0, scale)
    p = traj.position(t)
    lat, lon = mercator_inverse(p[:, 0] + mx0, p[:, 1] + my0, scale)
    roll, pitch, yaw = traj.euler(t)
    R = traj.rotation(t)
    cy, sy = np.cos(yaw), np.sin(yaw)

    def level(v: np.ndarray) -> np.ndarray:  # world -> heading-aligned, earth-parallel frame
        return np.stack([cy * v[:, 0] + sy * v[:, 1], -sy * v[:, 0] + cy * v[:, 1], v[:, 2]], 1)

    v = traj.velocity(t)
    a = traj.acceleration(t) + np.array([0.0, 0.0, GRAVITY])
    imu = traj.imu(t)
    w_world = np.einsum("nij,nj->ni", R, imu[:, 3:])
    out = np.zeros((len(t), 30))
    out[:, 0], out[:, 1], out[:, 2] = lat, lon, alt0 + p[:, 2]
    out[:, 3], out[:, 4], out[:, 5] = roll, pitch, yaw
    out[:, 6], out[:, 7] = v[:, 1], v[:, 0]
    out[:, 8:11] = level(v)
    out[:, 11:14] = imu[:, :3]
    out[:, 14:17] = level(a)
    out[:, 17:20] = imu[:, 3:]
    out[:, 20:23] = level(w_world)
    out[:, 23], out[:, 24] = 0.05, 0.02
    out[:, 25:30] = (4, 10, 5, 5, 0)
    return out


def format_oxts_line(rec: np.ndarray) -> str:
    """One OXTS text line: 25 floats (shortest round-trip repr) and 5 integers."""
    return " ".join([repr(float(x)) for x in rec[:25]] + [str(int(x)) for x in rec[25:]])


def _epoch_ns(stamp: str) -> int:
    d = dt.datetime.strptime(stamp[:19], "%Y-%m-%d %H:%M:%S")
    return calendar.timegm(d.timetuple()) * 1_000_000_000 + int(stamp[20:29])


def format_timestamp(ns: int) -> str:
    """UTC POSIX nanoseconds -> KITTI ``YYYY-MM-DD HH:MM:SS.nnnnnnnnn``."""
    sec, frac = divmod(int(ns), 1_000_000_000)
    day = dt.datetime(1970, 1, 1) + dt.timedelta(seconds=sec)
    return day.strftime("%Y-%m-%d %H:%M:%S") + f".{frac:09d}"


# ----------------------------------------------------------------------------------------- writer helpers
def _write_lines(path: Path, lines: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(line + "\n" for line in lines))


def save_npz_deterministic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Like ``np.savez`` (uncompressed: fast) with fixed member dates: equal arrays give equal bytes."""
    with zipfile.ZipFile(path, "w", allowZip64=True) as zf:
        for name, arr in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            zf.writestr(info, buf.getvalue(), compress_type=zipfile.ZIP_STORED)


def _drive_number(drive: str) -> int:
    parts = drive.split("_drive_")
    if len(parts) != 2 or parts[0] != DATE or not parts[1].isdigit() or len(parts[1]) != 4:
        raise SynthKittiError(f"drive name {drive!r} is not of the form {DATE}_drive_NNNN")
    return int(parts[1])


def drive_names(count: int, first: int = 9001) -> tuple[str, ...]:
    """``count`` synthetic drive names starting at ``2011_09_26_drive_9001``."""
    return tuple(f"{DATE}_drive_{first + i:04d}" for i in range(count))


def _render_camera(world, T_world_cam: np.ndarray, K: np.ndarray, width: int, height: int):
    """Render with KITTI's pixel convention: P_rect gives 1-based pixel coordinates (the devkit's MATLAB
    heritage, followed by monodepth2's ``round(u) - 1``), so 0-based pixel c is centred at u = c + 1."""
    K0 = np.array(K, dtype=np.float64, copy=True)
    K0[0, 2] -= 1.0
    K0[1, 2] -= 1.0
    return world.render_camera(T_world_cam, K0, width, height)


# ----------------------------------------------------------------------------------------- main entry
def write_kitti_raw(
    out_root: str | Path,
    *,
    drives: tuple[str, ...] | list[str] = DEFAULT_DRIVES,
    n_frames: int = 40,
    width: int = FULL_WIDTH,
    height: int = FULL_HEIGHT,
    seed: int = 0,
    gap: bool = False,
    n_azimuth: int = 2048,
    overwrite: bool = False,
    progress: bool = False,
    motion: str = "gentle",
    imu_noise: str = "none",
) -> list[Path]:
    """Write synthetic KITTI raw drives and their truth files; returns the ``<drive>_sync`` folders.

    ``motion``: ``gentle`` (the default drives: nearly constant speed, a gentle curve) or a
    :data:`~selfodom_data.synth.motion.REGIMES` name (``wide``, ``urban``: speed plateaus with acceleration,
    braking and a stop, curves and sharp corners; the benchmark drives). ``imu_noise``: ``none`` (exact
    readings) or an :data:`~selfodom_data.synth.imu_noise.IMU_NOISE` model applied to the OXTS
    accelerometer and gyroscope columns (the truth file keeps the exact readings and the drawn biases).

    ``gap=True`` removes ``GAP_LENGTH`` s of extract OXTS inside the interval after camera frame
    n_frames // 2 (recorded in ``truth["imu_gap"]``).  Each drive is written under a hidden temporary name
    and renamed when complete; existing drives raise ``SynthKittiError`` unless ``overwrite``.
    """
    import cv2

    out_root = Path(out_root)
    drives = tuple(drives)
    if n_frames < 2:
        raise SynthKittiError(f"n_frames must be >= 2, got {n_frames}")
    if width < 16 or height < 16:
        raise SynthKittiError(f"image size {width}x{height} is too small (min 16x16)")
    if motion != "gentle" and motion not in REGIMES:
        raise SynthKittiError(f"motion {motion!r}: choose gentle or one of {', '.join(REGIMES)}")
    if imu_noise not in IMU_NOISE:
        raise SynthKittiError(f"imu_noise {imu_noise!r}: choose one of {', '.join(IMU_NOISE)}")
    if not drives or len(set(drives)) != len(drives):
        raise SynthKittiError(f"drives must be a non-empty list of distinct names, got {drives}")
    numbers = [_drive_number(d) for d in drives]
    date_dir = out_root / DATE
    truth_dir = out_root / "synth_truth"
    texts = calib_texts(width, height)
    for name, text in texts.items():
        f = date_dir / name
        if f.exists() and f.read_text() != text and not overwrite:
            raise SynthKittiError(
                f"{f} exists with other calibration values (another image size?); "
                "use a new output folder or --overwrite (overwrite=True)"
            )
    params = synth_params(n_frames, width, height, seed, gap, n_azimuth, motion, imu_noise)
    done = set() if overwrite else drives_already_written(out_root, drives, params)

    date_dir.mkdir(parents=True, exist_ok=True)
    truth_dir.mkdir(parents=True, exist_ok=True)
    for name, text in texts.items():
        tmp = date_dir / f".{name}.partial"
        tmp.write_text(text)
        tmp.replace(date_dir / name)
    calib = kitti_calib(texts)
    K = calib["K_cam2"]
    T_imu_cam2 = np.linalg.inv(calib["T_cam2_imu"])
    T_imu_velo = np.linalg.inv(calib["T_velo_imu"])

    bar = None
    todo = [d for d in drives if d not in done]
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=n_frames * len(todo), unit="frame", desc="synth kitti", dynamic_ncols=True)
    written = []
    try:
        for drive, number in zip(drives, numbers, strict=True):
            if drive in done:
                written.append(date_dir / f"{drive}_sync")  # skipped (the caller says so)
                continue
            tmp = truth_dir / f".{drive}.json.partial"  # parameters first: the sync rename commits
            tmp.write_text(json.dumps(params, sort_keys=True) + "\n")
            tmp.replace(truth_dir / f"{drive}.json")
            written.append(
                _write_drive(
                    out_root,
                    drive,
                    number,
                    n_frames,
                    width,
                    height,
                    seed,
                    gap,
                    n_azimuth,
                    K,
                    T_imu_cam2,
                    T_imu_velo,
                    calib,
                    overwrite,
                    bar,
                    cv2,
                    motion,
                    imu_noise,
                )
            )
    finally:
        if bar is not None:
            bar.close()
    return written


def synth_params(
    n_frames: int = 40,
    width: int = FULL_WIDTH,
    height: int = FULL_HEIGHT,
    seed: int = 0,
    gap: bool = False,
    n_azimuth: int = 2048,
    motion: str = "gentle",
    imu_noise: str = "none",
) -> dict[str, Any]:
    """The generator parameters recorded in ``synth_truth/<drive>.json`` (what a rerun compares);
    ``motion`` and ``imu_noise`` only when not the default (earlier drives keep their parameters)."""
    params: dict[str, Any] = {
        "n_frames": int(n_frames),
        "width": int(width),
        "height": int(height),
        "seed": int(seed),
        "gap": bool(gap),
        "n_azimuth": int(n_azimuth),
    }
    if motion != "gentle":
        params["motion"] = motion
    if imu_noise != "none":
        params["imu_noise"] = imu_noise
    return params


def drives_already_written(out_root: str | Path, drives: Sequence[str], params: dict) -> set[str]:
    """The ``drives`` that exist under ``out_root``, complete and written with ``params`` (a rerun skips
    them). Raises ``SynthKittiError`` for a drive that exists with other or unknown parameters."""
    out_root = Path(out_root)
    done: set[str] = set()
    for d in drives:
        truth = out_root / "synth_truth"
        targets = (out_root / DATE / f"{d}_sync", out_root / DATE / f"{d}_extract", truth / f"{d}.npz")
        existing = [p for p in targets if p.exists()]
        if not existing:
            continue
        if len(existing) == len(targets) and _read_params(truth / f"{d}.json") == params:
            done.add(d)  # the same drive with the same parameters: nothing to do (reruns are cheap)
            continue
        raise SynthKittiError(
            f"{existing[0]} already exists with other or unknown generator parameters "
            "(--overwrite / overwrite=True replaces it)"
        )
    return done


def _read_params(path: Path) -> dict | None:
    """Generator parameters recorded next to a drive's truth file (None when absent or unreadable)."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _write_drive(
    out_root: Path,
    drive: str,
    number: int,
    n_frames: int,
    width: int,
    height: int,
    seed: int,
    gap: bool,
    n_azimuth: int,
    K: np.ndarray,
    T_imu_cam2: np.ndarray,
    T_imu_velo: np.ndarray,
    calib: dict[str, np.ndarray],
    overwrite: bool,
    bar,
    cv2,
    motion: str = "gentle",
    imu_noise: str = "none",
) -> Path:
    date_dir = out_root / DATE
    ss = np.random.SeedSequence([int(seed), number])
    drive_seed = int(ss.generate_state(1)[0])
    rng = np.random.default_rng(ss.spawn(1)[0])
    traj: Trajectory = (
        Trajectory(drive_seed)
        if motion == "gentle"
        else ProfileTrajectory(drive_seed, REGIMES[motion], duration=n_frames * CAMERA_PERIOD)
    )
    origin = (LAT0 + rng.uniform(-0.01, 0.01), LON0 + rng.uniform(-0.01, 0.01), ALT0 + rng.uniform(-3, 3))

    # clocks (integer nanoseconds)
    epoch = _epoch_ns(EPOCH0) + (number - 9001) * 1000 * 1_000_000_000
    jit = np.concatenate([[0.0], rng.uniform(-CAMERA_JITTER, CAMERA_JITTER, n_frames - 1)])
    cam_ns = epoch + np.round((np.arange(n_frames) * CAMERA_PERIOD + jit) * 1e9).astype(np.int64)
    t_cam = (cam_ns - epoch) * 1e-9
    n_ext = int(np.ceil((t_cam[-1] + 2 * EXTRACT_LEAD) / OXTS_PERIOD)) + 1
    ext_rel = -EXTRACT_LEAD + np.arange(n_ext) * OXTS_PERIOD + rng.uniform(-OXTS_JITTER, OXTS_JITTER, n_ext)
    ext_ns = epoch + np.round(ext_rel * 1e9).astype(np.int64)
    imu_gap = np.array([np.nan, np.nan])
    if gap:
        g0 = t_cam[n_frames // 2] + 0.02
        keep = ((ext_ns - epoch) * 1e-9 < g0) | ((ext_ns - epoch) * 1e-9 >= g0 + GAP_LENGTH)
        ext_ns = ext_ns[keep]
        trel = (ext_ns - epoch) * 1e-9
        imu_gap = np.array([trel[trel < g0].max(), trel[trel >= g0 + GAP_LENGTH].min()])
    # two duplicated stamps (the packet is repeated verbatim: same stamp, same values)
    dup = np.sort(np.array([len(ext_ns) // 3, (2 * len(ext_ns)) // 3]))
    ext_ns = np.insert(ext_ns, dup + 1, ext_ns[dup])
    t_ext = (ext_ns - epoch) * 1e-9

    world = make_world(drive_seed, traj, t_range=(float(t_ext[0]) - 2.0, float(t_cam[-1]) + 15.0))

    tmp_sync = date_dir / f".{drive}_sync.partial"
    tmp_ext = date_dir / f".{drive}_extract.partial"
    for tmp in (tmp_sync, tmp_ext):
        if tmp.exists():
            shutil.rmtree(tmp)
    img_dir = tmp_sync / "image_02" / "data"
    velo_dir = tmp_sync / "velodyne_points" / "data"
    oxts_dir = tmp_sync / "oxts" / "data"
    for d in (img_dir, velo_dir, oxts_dir, tmp_ext / "oxts" / "data"):
        d.mkdir(parents=True)

    T_wi = traj.pose(t_cam)
    T_wc = T_wi @ T_imu_cam2
    T_wv = T_wi @ T_imu_velo
    depth_all = np.zeros((n_frames, height, width), np.float32)
    rec = oxts_records(traj, t_cam, origin)
    noise = IMU_NOISE[imu_noise]
    noise_rng = np.random.default_rng(np.random.SeedSequence([int(seed), number, 2718]))
    bias = None
    if noise is not None:  # the sync packets are readings of the same IMU: same bias, own white noise
        rec_imu, bias = add_imu_noise(rec[:, IMU_COLUMNS], 1.0 / CAMERA_PERIOD, noise, noise_rng)
        rec[:, IMU_COLUMNS] = rec_imu
    n_points = np.zeros(n_frames, np.int64)
    for i in range(n_frames):
        rgb, depth = _render_camera(world, T_wc[i], K, width, height)
        depth_all[i] = depth
        if not cv2.imwrite(
            str(img_dir / f"{i:010d}.png"),
            np.ascontiguousarray(rgb[:, :, ::-1]),
            [cv2.IMWRITE_PNG_COMPRESSION, 1],
        ):
            raise OSError(f"cannot write {img_dir / f'{i:010d}.png'}")
        pts = world.render_lidar(T_wv[i], n_azimuth=n_azimuth)
        n_points[i] = len(pts)
        pts.tofile(velo_dir / f"{i:010d}.bin")
        (oxts_dir / f"{i:010d}.txt").write_text(format_oxts_line(rec[i]) + "\n")
        if bar is not None:
            bar.update(1)
    stamps = [format_timestamp(n) for n in cam_ns]
    half_sweep = int(0.0516 * 1e9)
    _write_lines(tmp_sync / "image_02" / "timestamps.txt", stamps)
    _write_lines(tmp_sync / "oxts" / "timestamps.txt", stamps)
    _write_lines(tmp_sync / "oxts" / "dataformat.txt", list(_DATAFORMAT))
    _write_lines(tmp_sync / "velodyne_points" / "timestamps.txt", stamps)
    _write_lines(
        tmp_sync / "velodyne_points" / "timestamps_start.txt",
        [format_timestamp(n - half_sweep) for n in cam_ns],
    )
    _write_lines(
        tmp_sync / "velodyne_points" / "timestamps_end.txt",
        [format_timestamp(n + half_sweep) for n in cam_ns],
    )

    rec_e = oxts_records(traj, t_ext, origin)
    if noise is not None:
        rec_e[:, IMU_COLUMNS], _ = add_imu_noise(
            rec_e[:, IMU_COLUMNS], 1.0 / OXTS_PERIOD, noise, noise_rng, bias
        )
    for j in range(len(t_ext)):
        (tmp_ext / "oxts" / "data" / f"{j:010d}.txt").write_text(format_oxts_line(rec_e[j]) + "\n")
    _write_lines(tmp_ext / "oxts" / "timestamps.txt", [format_timestamp(int(n)) for n in ext_ns])
    _write_lines(tmp_ext / "oxts" / "dataformat.txt", list(_DATAFORMAT))

    truth = {
        "timestamp": cam_ns * 1e-9,
        "timestamp_ns": cam_ns,
        "time": t_cam,
        "T_world_imu": T_wi,
        "T_world_cam2": T_wc,
        "T_world_velo": T_wv,
        "depth_cam2": depth_all,
        "K_cam2": K,
        "P_rect_02": calib["P_rect_02"],
        "T_cam2_imu": calib["T_cam2_imu"],
        "T_velo_imu": calib["T_velo_imu"],
        "imu_t": ext_ns * 1e-9,
        "imu_t_ns": ext_ns,
        "imu_time": t_ext,
        "imu": traj.imu(t_ext),
        "imu_gap": imu_gap,
        "lidar_points": n_points,
        "origin_lat_lon_alt": np.array(origin),
        "epoch_ns": np.int64(epoch),
        "image_size": np.array([width, height]),
        "seed": np.int64(seed),
        "drive_seed": np.int64(drive_seed),
    }
    if noise is not None and bias is not None:
        truth["imu_measured"] = rec_e[:, IMU_COLUMNS]  # what the extract OXTS files hold
        truth["imu_bias"] = bias  # ax ay az (m/s^2) wx wy wz (rad/s), body frame
        truth["imu_noise"] = np.array(json.dumps(noise.to_dict()))
    if motion != "gentle":
        truth["speed"] = np.linalg.norm(traj.velocity(t_cam), axis=1)  # m/s at the camera frames
    truth_path = out_root / "synth_truth" / f"{drive}.npz"
    tmp_truth = truth_path.with_name(f".{drive}.npz.partial")
    save_npz_deterministic(tmp_truth, truth)

    final_sync, final_ext = date_dir / f"{drive}_sync", date_dir / f"{drive}_extract"
    for final in (final_sync, final_ext):
        if final.exists() and overwrite:
            shutil.rmtree(final)
    if truth_path.exists() and overwrite:
        truth_path.unlink()
    tmp_ext.rename(final_ext)
    tmp_truth.rename(truth_path)
    tmp_sync.rename(final_sync)
    return final_sync
