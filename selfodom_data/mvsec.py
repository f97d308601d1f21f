"""MVSEC reader: the released HDF5 files (``<seq>_data.hdf5``, ``<seq>_gt.hdf5``) and the Kalibr-style
calibration ``camchain-imucam-<scene>.yaml`` (plain or inside ``<scene>_calib.zip``), plus the DAVIS
fisheye (equidistant) undistort + rectify maps.

Layout and units: see ``docs/mvsec.md`` and the reference notes. Every dataset is validated for shape
and dtype against the documented layout before use, timestamps for monotonicity; a violation raises
``MvsecError`` with a one-line message ``<file>: <dataset path>: <what is wrong>``.

Frames: ``T_cam_imu`` maps IMU-frame points to the (raw) camera frame; the yaml
``rectification_matrix`` R maps raw-camera points to rectified-camera points (``x_rect = R x_raw``);
``projection_matrix`` P projects rectified-camera points to rectified pixels (OpenCV convention: integer
pixel coordinates are pixel centres). Metres, seconds (ROS epoch).
"""

from __future__ import annotations

import io
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

DAVIS_HEIGHT, DAVIS_WIDTH = 260, 346
VISENSOR_HEIGHT, VISENSOR_WIDTH = 480, 752

# dataset path -> (dtype, shape template); None = any length. From the converter mvsec_h5py.py
# (daniilidis-group/mvsec, branch mvsec_hdf5) as summarised in docs/mvsec.md.
DATA_LAYOUT: dict[str, tuple[str, tuple[int | None, ...]]] = {
    "davis/left/image_raw": ("uint8", (None, DAVIS_HEIGHT, DAVIS_WIDTH)),
    "davis/left/image_raw_ts": ("float64", (None,)),
    "davis/left/imu": ("float64", (None, 6)),
    "davis/left/imu_ts": ("float64", (None,)),
    "velodyne/scans": ("float32", (None, None, 4)),
    "velodyne/scans_ts": ("float64", (None,)),
    "visensor/imu": ("float64", (None, 6)),
    "visensor/imu_ts": ("float64", (None,)),
    "visensor/left/image_raw": ("uint8", (None, VISENSOR_HEIGHT, VISENSOR_WIDTH)),
    "visensor/left/image_raw_ts": ("float64", (None,)),
}
GT_LAYOUT: dict[str, tuple[str, tuple[int | None, ...]]] = {
    "davis/left/depth_image_rect": ("float32", (None, DAVIS_HEIGHT, DAVIS_WIDTH)),
    "davis/left/depth_image_rect_ts": ("float64", (None,)),
    "davis/left/depth_image_raw": ("float32", (None, DAVIS_HEIGHT, DAVIS_WIDTH)),
    "davis/left/depth_image_raw_ts": ("float64", (None,)),
    "davis/left/pose": ("float64", (None, 4, 4)),
    "davis/left/pose_ts": ("float64", (None,)),
    "davis/left/odometry": ("float64", (None, 4, 4)),
    "davis/left/odometry_ts": ("float64", (None,)),
}
# Streams whose stamps may repeat (the IMU resampler drops duplicates); all others strictly increase.
NON_DECREASING_TS = ("davis/left/imu_ts", "visensor/imu_ts")


class MvsecError(ValueError):
    """Bad MVSEC input. The message is one line naming the file and the dataset path or yaml key."""


class ScanLayoutWarning(UserWarning):
    """The 4th column of ``velodyne/scans`` does not look like intensity (see docs/mvsec.md)."""


# ============================================================================================ HDF5 files
def sequence_files(root: str | Path, sequence: str) -> tuple[Path, Path]:
    """``(<seq>_data.hdf5, <seq>_gt.hdf5)`` under ``root`` or ``root/<scene>/``; raises when missing."""
    root = Path(root)
    scene = scene_of(sequence)
    out = []
    for kind in ("data", "gt"):
        name = f"{sequence}_{kind}.hdf5"
        cands = [root / name, root / scene / name, root / sequence / name]
        hit = next((c for c in cands if c.is_file()), None)
        if hit is None:
            raise MvsecError(f"{root / name}: file not found (also looked in {root / scene}/ and "
                             f"{root / sequence}/)")
        out.append(hit)
    return out[0], out[1]


def scene_of(sequence: str) -> str:
    """``outdoor_day2`` -> ``outdoor_day`` (the calibration scene: the name without trailing digits)."""
    return sequence.rstrip("0123456789")


def find_sequences(root: str | Path) -> list[str]:
    """Sequence names with both a ``_data.hdf5`` and a ``_gt.hdf5`` under ``root`` (or one level down)."""
    root = Path(root)
    found = set()
    for p in list(root.glob("*_data.hdf5")) + list(root.glob("*/*_data.hdf5")):
        seq = p.name[: -len("_data.hdf5")]
        if (p.parent / f"{seq}_gt.hdf5").is_file():
            found.add(seq)
    return sorted(found)


class MvsecSequence:
    """Validated access to one sequence's ``_data`` and ``_gt`` HDF5 files (opened read-only, lazily)."""

    def __init__(self, data_path: str | Path, gt_path: str | Path):
        self.data_path = Path(data_path)
        self.gt_path = Path(gt_path)
        self._files: dict[str, Any] = {}
        self._ts_cache: dict[str, np.ndarray] = {}
        self._scan_layout: str | None = None

    @classmethod
    def open(cls, root: str | Path, sequence: str) -> MvsecSequence:
        return cls(*sequence_files(root, sequence))

    # -- files ----------------------------------------------------------------------------------------
    def _kind(self, name: str) -> str:
        if name in DATA_LAYOUT:
            return "data"
        if name in GT_LAYOUT:
            return "gt"
        raise KeyError(f"{name}: not a dataset of the documented MVSEC layout")

    def path_of(self, name: str) -> Path:
        return self.data_path if self._kind(name) == "data" else self.gt_path

    def _file(self, kind: str):
        import h5py

        if kind not in self._files:
            p = self.data_path if kind == "data" else self.gt_path
            if not p.is_file():
                raise MvsecError(f"{p}: file not found")
            try:
                self._files[kind] = h5py.File(p, "r")
            except OSError as e:
                raise MvsecError(f"{p}: not a readable HDF5 file ({e})") from e
        return self._files[kind]

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()

    def __enter__(self) -> MvsecSequence:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def attrs(self, kind: str = "data") -> dict[str, Any]:
        """Root attributes of the data or gt file (the released files carry none)."""
        return dict(self._file(kind).attrs)

    # -- validated datasets ----------------------------------------------------------------------------
    def has(self, name: str) -> bool:
        return name in self._file(self._kind(name))

    def dataset(self, name: str):
        """The h5py dataset ``name`` after checking presence, dtype and shape against the layout."""
        import h5py

        kind = self._kind(name)
        f = self._file(kind)
        path = self.path_of(name)
        dtype, tmpl = (DATA_LAYOUT if kind == "data" else GT_LAYOUT)[name]
        if name not in f:
            raise MvsecError(f"{path}: dataset {name} missing")
        ds = f[name]
        if not isinstance(ds, h5py.Dataset):
            raise MvsecError(f"{path}: {name} is a group, not a dataset")
        if ds.dtype != np.dtype(dtype):
            raise MvsecError(f"{path}: {name} has dtype {ds.dtype}, documented {dtype}")
        if len(ds.shape) != len(tmpl) or any(t is not None and s != t for s, t in zip(ds.shape, tmpl,
                                                                                        strict=True)):
            want = "(" + ", ".join("N" if t is None else str(t) for t in tmpl) + ")"
            raise MvsecError(f"{path}: {name} has shape {ds.shape}, documented {want}")
        if name.endswith("_ts"):
            data = name[:-3]
            if data in f and f[data].shape[0] != ds.shape[0]:
                raise MvsecError(f"{path}: {name} has {ds.shape[0]} stamps but {data} has "
                                 f"{f[data].shape[0]} entries")
        return ds

    def timestamps(self, name: str) -> np.ndarray:
        """Stamps (N,) float64 s of ``name`` (the ``_ts`` dataset); finite and increasing, else error."""
        ts_name = name if name.endswith("_ts") else f"{name}_ts"
        if ts_name in self._ts_cache:
            return self._ts_cache[ts_name]
        self.dataset(ts_name[:-3])  # validates the data's shape and the pairing below
        t = np.asarray(self.dataset(ts_name)[...], dtype=np.float64)
        path = self.path_of(ts_name)
        if not np.all(np.isfinite(t)):
            i = int(np.nonzero(~np.isfinite(t))[0][0])
            raise MvsecError(f"{path}: {ts_name} has a non-finite stamp at index {i}")
        d = np.diff(t)
        bad = np.nonzero(d < 0 if ts_name in NON_DECREASING_TS else d <= 0)[0]
        if len(bad):
            i = int(bad[0])
            raise MvsecError(f"{path}: {ts_name} not increasing at index {i + 1} "
                             f"({t[i]:.6f} -> {t[i + 1]:.6f} s)")
        self._ts_cache[ts_name] = t
        return t

    def read(self, name: str, indices: np.ndarray | slice) -> np.ndarray:
        """Rows ``indices`` (sorted, unique ints or a slice) of dataset ``name`` as numpy."""
        ds = self.dataset(name)
        if isinstance(indices, slice):
            return ds[indices]
        idx = np.asarray(indices, dtype=np.int64)
        if len(idx) == 0:
            return np.zeros((0, *ds.shape[1:]), dtype=ds.dtype)
        a, b = int(idx[0]), int(idx[-1])
        if b - a + 1 <= 4 * len(idx) + 8:  # one contiguous read, then pick (h5py fancy indexing is slow)
            block = ds[a:b + 1]
            return block if b - a + 1 == len(idx) else block[idx - a]
        return np.stack([ds[int(i)] for i in idx])

    def imu(self, source: str = "davis") -> tuple[np.ndarray, np.ndarray]:
        """``(t (M,) s, imu (M,6))`` = ax, ay, az (m/s^2), gx, gy, gz (rad/s) in the IMU's own frame."""
        name = {"davis": "davis/left/imu", "visensor": "visensor/imu"}[source]
        t = self.timestamps(name)
        v = np.asarray(self.dataset(name)[...], dtype=np.float64)
        if not np.all(np.isfinite(v)):
            i = int(np.nonzero(~np.isfinite(v).all(axis=1))[0][0])
            raise MvsecError(f"{self.path_of(name)}: {name} has a non-finite sample at index {i}")
        return t, v

    def poses(self, source: str = "pose") -> tuple[np.ndarray, np.ndarray]:
        """``(t (M,) s, T_world_cam (M,4,4))`` of the raw left DAVIS camera (``pose`` or ``odometry``)."""
        name = {"pose": "davis/left/pose", "odometry": "davis/left/odometry"}[source]
        t = self.timestamps(name)
        T = np.asarray(self.dataset(name)[...], dtype=np.float64)
        path = self.path_of(name)
        finite = np.isfinite(T).all(axis=(1, 2))
        if not finite.all():
            raise MvsecError(f"{path}: {name} has a non-finite pose at index {int(np.argmin(finite))}")
        R = T[:, :3, :3]
        err = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2))
        bottom = np.abs(T[:, 3] - np.array([0, 0, 0, 1.0])).max(axis=1)
        bad = np.nonzero((err > 1e-3) | (bottom > 1e-9))[0]
        if len(bad):
            raise MvsecError(f"{path}: {name}[{int(bad[0])}] is not a rigid transform "
                             f"(|R R^T - I| = {err[bad[0]]:.2g}, last row {T[bad[0], 3].tolist()})")
        return t, T

    # -- velodyne ---------------------------------------------------------------------------------------
    def scan_points(self, index: int) -> np.ndarray:
        """Points (P,3) float64 of scan ``index`` in the Velodyne frame (NaN padding removed).

        The row layout is detected on the first scan read from this file (``detect_scan_layout``); a
        ``ScanLayoutWarning`` is emitted once when the 4th column does not look like intensity.
        """
        s = np.asarray(self.dataset("velodyne/scans")[int(index)], dtype=np.float64)
        s = s[np.isfinite(s[:, :3]).all(axis=1)]
        if self._scan_layout is None:
            self._scan_layout, why = detect_scan_layout(s)
            if why:
                warnings.warn(f"{self.data_path}: velodyne/scans: 4th column does not look like intensity "
                              f"({why}); reading rows as {self._scan_layout}", ScanLayoutWarning,
                              stacklevel=2)
        if self._scan_layout == "interleaved":
            s = s[0::2]
        return s[:, :3]

    @property
    def scan_layout(self) -> str | None:
        return self._scan_layout


def detect_scan_layout(rows: np.ndarray) -> tuple[str, str | None]:
    """Guess how a scan's NaN-free (P,4) rows are laid out -> ``(layout, reason or None)``.

    ``"xyzi"``: rows are x, y, z, intensity (PointCloud2 point_step 16): the 4th column is finite,
    non-negative and varies. ``"interleaved"``: point_step 32 (PCL PointXYZI) read as (-1,4): rows
    alternate [x, y, z, 1.0] and [intensity, pad, pad, pad]; detected by the even rows' 4th column being
    exactly 1.0. Anything else -> ``"xyz"`` (4th column ignored), with a reason.
    """
    r = np.asarray(rows, dtype=np.float64)
    if len(r) == 0:
        return "xyzi", None
    c = r[:, 3]
    if len(r) >= 4 and len(r) % 2 == 0 and np.all(c[0::2] == 1.0) and not np.all(c[1::2] == 1.0):
        return "interleaved", "every other row has 1.0 in column 4 (PCL PointXYZI padding, point_step 32)"
    if not np.all(np.isfinite(c)):
        return "xyz", "column 4 has non-finite values"
    if np.any(c < 0):
        return "xyz", "column 4 has negative values"
    if len(r) > 1 and np.ptp(c) == 0:
        return "xyz", f"column 4 is constant ({c[0]:g})"
    return "xyzi", None


# ============================================================================================ calibration
@dataclass(frozen=True)
class CameraCalib:
    """One camera of the camchain yaml. Matrices as numpy; ``None`` where the key is absent."""

    name: str
    source: str  # file (and zip member) it came from, for messages
    camera_model: str | None
    distortion_model: str | None
    distortion_coeffs: np.ndarray | None
    intrinsics: np.ndarray | None  # fu, fv, cu, cv
    resolution: tuple[int, int] | None  # width, height
    rectification_matrix: np.ndarray | None  # 3x3, raw camera -> rectified camera
    projection_matrix: np.ndarray | None  # 3x4, rectified camera -> rectified pixels
    T_cam_imu: np.ndarray | None  # 4x4
    T_cn_cnm1: np.ndarray | None  # 4x4, previous camera -> this camera

    def require(self, key: str) -> Any:
        v = getattr(self, key)
        if v is None:
            raise MvsecError(f"{self.source}: calibration key {self.name}.{key} missing")
        return v

    @property
    def K(self) -> np.ndarray:
        fu, fv, cu, cv = self.require("intrinsics")
        return np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])

    @property
    def D(self) -> np.ndarray:
        return self.require("distortion_coeffs")

    @property
    def R_rect(self) -> np.ndarray:
        return self.require("rectification_matrix")

    @property
    def P_rect(self) -> np.ndarray:
        return self.require("projection_matrix")

    @property
    def R_rect4(self) -> np.ndarray:
        """4x4 ``T_rect_raw``: the rectification rotation as a rigid transform (raw -> rectified)."""
        T = np.eye(4)
        T[:3, :3] = self.R_rect
        return T


@dataclass(frozen=True)
class MvsecCalibration:
    """A parsed ``camchain-imucam-<scene>.yaml``."""

    source: str
    cameras: dict[str, CameraCalib] = field(default_factory=dict)
    T_cam0_lidar_: np.ndarray | None = None

    def cam(self, name: str) -> CameraCalib:
        if name not in self.cameras:
            raise MvsecError(f"{self.source}: calibration key {name} missing")
        return self.cameras[name]

    @property
    def T_cam0_lidar(self) -> np.ndarray:
        """4x4 Velodyne frame -> raw left DAVIS camera frame."""
        if self.T_cam0_lidar_ is None:
            raise MvsecError(f"{self.source}: calibration key T_cam0_lidar missing")
        return self.T_cam0_lidar_

    def T_cam0_visensor_imu(self) -> np.ndarray:
        """4x4 VI-Sensor IMU -> raw left DAVIS camera: ``inv(T_c1_c0) @ inv(T_c2_c1) @ T_c2_imu``."""
        from selfodom_data.poses import se3_inv as invert_se3

        c1, c2 = self.cam("cam1"), self.cam("cam2")
        return invert_se3(c1.require("T_cn_cnm1")) @ invert_se3(c2.require("T_cn_cnm1")) @ c2.require(
            "T_cam_imu")


def _matrix(v: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=np.float64)
        if a.size != int(np.prod(shape)):
            raise ValueError(f"{a.size} values")
        a = a.reshape(shape)
    except (TypeError, ValueError) as e:
        raise MvsecError(f"{where}: expected {'x'.join(map(str, shape))} numbers ({e})") from e
    if not np.all(np.isfinite(a)):
        raise MvsecError(f"{where}: non-finite values")
    return a


def _rigid(v: Any, where: str) -> np.ndarray:
    a = _matrix(v, (4, 4), where) if np.asarray(v).size == 16 else None
    if a is None:
        a3 = _matrix(v, (3, 4), where)
        a = np.vstack([a3, [0, 0, 0, 1.0]])
    return a


def parse_calibration(text: str, source: str) -> MvsecCalibration:
    """Parse the yaml text of a camchain file. ``source`` names it in error messages.

    Tolerates stray text before the first top-level key (the outdoor_night file had some until the
    2018-01-23 fix) with a warning.
    """
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        lines = text.splitlines()
        start = next((i for i, ln in enumerate(lines) if ln.startswith(("cam0:", "T_cam0_lidar:"))), None)
        if not start:
            raise MvsecError(f"{source}: not valid yaml ({str(e).splitlines()[0]})") from e
        warnings.warn(f"{source}: ignoring {start} stray line(s) before the first yaml key", stacklevel=2)
        doc = yaml.safe_load("\n".join(lines[start:]))
    if not isinstance(doc, dict):
        raise MvsecError(f"{source}: not a camchain yaml (top level is not a mapping)")
    cams = {}
    for key in sorted(k for k in doc if isinstance(k, str) and k.startswith("cam") and k[3:].isdigit()):
        c = doc[key]
        if not isinstance(c, dict):
            raise MvsecError(f"{source}: calibration key {key} is not a mapping")
        w = f"{source}: {key}"

        def opt(k: str, fn, c=c, w=w):
            return fn(c[k], f"{w}.{k}") if c.get(k) is not None else None

        res = opt("resolution", lambda v, ww: tuple(int(x) for x in _matrix(v, (2,), ww)))
        cams[key] = CameraCalib(
            name=key, source=source,
            camera_model=c.get("camera_model"), distortion_model=c.get("distortion_model"),
            distortion_coeffs=opt("distortion_coeffs",
                                  lambda v, ww: _matrix(v, (len(np.ravel(v)),), ww)),
            intrinsics=opt("intrinsics", lambda v, ww: _matrix(v, (4,), ww)),
            resolution=res,
            rectification_matrix=opt("rectification_matrix", lambda v, ww: _matrix(v, (3, 3), ww)),
            projection_matrix=opt("projection_matrix", lambda v, ww: _matrix(v, (3, 4), ww)),
            T_cam_imu=opt("T_cam_imu", _rigid),
            T_cn_cnm1=opt("T_cn_cnm1", _rigid),
        )
    lidar = _rigid(doc["T_cam0_lidar"], f"{source}: T_cam0_lidar") if doc.get("T_cam0_lidar") is not None \
        else None
    return MvsecCalibration(source=source, cameras=cams, T_cam0_lidar_=lidar)


def load_calibration(path: str | Path, scene: str | None = None) -> MvsecCalibration:
    """Read ``camchain-imucam-<scene>.yaml`` or the ``<scene>_calib.zip`` that ships it."""
    p = Path(path)
    if not p.is_file():
        raise MvsecError(f"{p}: calibration file not found")
    if p.suffix.lower() == ".zip":
        try:
            with zipfile.ZipFile(p) as z:
                names = [n for n in z.namelist() if Path(n).name.startswith("camchain-imucam-")
                         and n.endswith(".yaml")]
                if scene:
                    exact = [n for n in names if Path(n).name == f"camchain-imucam-{scene}.yaml"]
                    names = exact or names
                if not names:
                    raise MvsecError(f"{p}: no camchain-imucam-*.yaml inside the zip")
                member = sorted(names)[0]
                text = io.TextIOWrapper(z.open(member), encoding="utf-8").read()
        except zipfile.BadZipFile as e:
            raise MvsecError(f"{p}: not a zip file ({e})") from e
        return parse_calibration(text, f"{p}:{member}")
    return parse_calibration(p.read_text(encoding="utf-8"), str(p))


def find_calibration(root: str | Path, scene: str) -> Path:
    """The calibration for ``scene`` under ``root``: the yaml (also in ``<scene>_calib/``) or the zip."""
    root = Path(root)
    name = f"camchain-imucam-{scene}.yaml"
    cands = [root / name, root / f"{scene}_calib" / name, root / scene / name, root / f"{scene}_calib.zip",
             root / scene / f"{scene}_calib.zip"]
    for c in cands:
        if c.is_file():
            return c
    raise MvsecError(f"{root / name}: calibration not found (nor {root / f'{scene}_calib.zip'})")


# ============================================================================================ rectification
def rectified_intrinsics(cam: CameraCalib, width: int, height: int) -> np.ndarray:
    """K (3,3) of the rectified camera (``projection_matrix[:, :3]``) scaled to ``width`` x ``height``."""
    from selfodom_data.projection import scale_intrinsics

    w0, h0 = cam.require("resolution")
    return np.asarray(scale_intrinsics(cam.P_rect[:, :3], width / w0, height / h0), dtype=np.float64)


def _check_fisheye(cam: CameraCalib) -> None:
    if cam.require("distortion_model") != "equidistant":
        raise MvsecError(f"{cam.source}: {cam.name}.distortion_model is {cam.distortion_model!r}; "
                         f"the DAVIS reader supports 'equidistant'")
    if len(cam.D) != 4:
        raise MvsecError(f"{cam.source}: {cam.name}.distortion_coeffs has {len(cam.D)} values, need 4")


def rectify_maps(cam: CameraCalib, width: int, height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(map_x, map_y, K_out)``: for every output (rectified, resized) pixel the raw-image position.

    Equidistant model through ``cv2.fisheye.initUndistortRectifyMap(K, D, R, K_out)``, where R is the
    yaml rectification matrix and ``K_out`` the rectified projection scaled to the output size, so the
    output lines up with ``depth_image_rect`` (carried to the same size) in one interpolation step.
    """
    import cv2

    _check_fisheye(cam)
    K_out = rectified_intrinsics(cam, width, height)
    mx, my = cv2.fisheye.initUndistortRectifyMap(cam.K, cam.D, cam.R_rect, K_out, (int(width), int(height)),
                                                 cv2.CV_32FC1)
    return mx, my, K_out


def rectify_image(image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """Remap a raw (H0,W0) uint8 image to the rectified grid (bilinear; 0 outside the raw image)."""
    import cv2

    return cv2.remap(np.ascontiguousarray(image), map_x, map_y, interpolation=cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def rectify_valid_mask(map_x: np.ndarray, map_y: np.ndarray, raw_size: tuple[int, int]) -> np.ndarray:
    """Output pixels whose bilinear footprint lies fully inside the raw image (``raw_size`` = (W0, H0))."""
    w0, h0 = raw_size
    return (map_x >= 0) & (map_y >= 0) & (map_x <= w0 - 1) & (map_y <= h0 - 1)


def raw_to_rectified_points(cam: CameraCalib, pts: np.ndarray, width: int, height: int) -> np.ndarray:
    """Raw pixel positions (P,2) -> rectified output pixel positions (P,2) (fisheye undistort + R + K_out)."""
    import cv2

    _check_fisheye(cam)
    K_out = rectified_intrinsics(cam, width, height)
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 1, 2)
    return cv2.fisheye.undistortPoints(p, cam.K, cam.D, R=cam.R_rect, P=K_out).reshape(-1, 2)


def hood_rows_rectified(cam: CameraCalib, raw_first_row: int, width: int, height: int) -> tuple[int, int]:
    """Row range ``[start, height)`` of the output image covering raw rows ``>= raw_first_row``.

    ``start`` is the smallest rectified row that raw row ``raw_first_row`` maps to over all columns
    (conservative: masks a few non-hood pixels rather than leave hood pixels in).
    """
    w0, _ = cam.require("resolution")
    xs = np.arange(w0, dtype=np.float64)
    pts = np.stack([xs, np.full_like(xs, float(raw_first_row))], axis=1)
    y = raw_to_rectified_points(cam, pts, width, height)[:, 1]
    start = int(np.clip(np.floor(y.min()), 0, height))
    return start, int(height)
