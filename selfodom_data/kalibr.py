"""Kalibr's ``camchain-imucam.yaml``: cameras with intrinsics, distortion, ``T_cam_imu``, ``T_cn_cnm1``.

Any dataset whose calibration comes from Kalibr reads it here (errors are raised as the caller's input
error class, one line naming the file and the key). Frames: ``T_cam_imu`` maps IMU-frame points to the
(raw) camera frame; ``T_cn_cnm1`` maps camera n-1 to camera n; an optional ``rectification_matrix`` R maps
raw-camera points to rectified-camera points (``x_rect = R x_raw``) and ``projection_matrix`` P projects
rectified-camera points to rectified pixels (OpenCV convention: integer pixel coordinates are pixel
centres). Metres. Distortion models: ``radtan`` (k1 k2 p1 p2 [k3], ``cv2``; ``radial-tangential`` as in
EuRoC's ``sensor.yaml``) and ``equidistant`` (k1..k4, ``cv2.fisheye``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import yaml

#: Spellings of the two distortion models -> the canonical Kalibr name.
DISTORTION_ALIASES = {
    "radtan": "radtan",
    "radial-tangential": "radtan",
    "plumb_bob": "radtan",
    "equidistant": "equidistant",
    "fisheye": "equidistant",
}


class CalibrationError(ValueError):
    """Bad calibration input (the default error class); the message names the file and the key."""


@dataclass(frozen=True)
class CameraCalib:
    """One camera of a camchain yaml. Matrices as numpy; ``None`` where the key is absent."""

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
    error: type[Exception] = field(default=CalibrationError, compare=False, repr=False)

    def require(self, key: str) -> Any:
        v = getattr(self, key)
        if v is None:
            raise self.error(f"{self.source}: calibration key {self.name}.{key} missing")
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


def matrix(
    v: Any, shape: tuple[int, ...], where: str, error: type[Exception] = CalibrationError
) -> np.ndarray:
    """``v`` as a finite float array of ``shape``; raises ``error`` naming ``where``."""
    try:
        a = np.asarray(v, dtype=np.float64)
        if a.size != int(np.prod(shape)):
            raise ValueError(f"{a.size} values")
        a = a.reshape(shape)
    except (TypeError, ValueError) as e:
        raise error(f"{where}: expected {'x'.join(map(str, shape))} numbers ({e})") from e
    if not np.all(np.isfinite(a)):
        raise error(f"{where}: non-finite values")
    return a


def rigid(v: Any, where: str, error: type[Exception] = CalibrationError) -> np.ndarray:
    """A 4x4 (or 3x4, padded) rigid transform from nested lists."""
    if np.asarray(v).size == 16:
        return matrix(v, (4, 4), where, error)
    return np.vstack([matrix(v, (3, 4), where, error), [0, 0, 0, 1.0]])


def parse_yaml(
    text: str,
    source: str,
    error: type[Exception] = CalibrationError,
    first_keys: tuple[str, ...] = ("cam0:",),
) -> Any:
    """yaml text -> document; stray text before the first top-level key (``first_keys``) is skipped with a
    warning (MVSEC's outdoor_night file had some until the 2018-01-23 fix)."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        lines = text.splitlines()
        start = next((i for i, ln in enumerate(lines) if ln.startswith(tuple(first_keys))), None)
        if not start:
            raise error(f"{source}: not valid yaml ({str(e).splitlines()[0]})") from e
        warnings.warn(f"{source}: ignoring {start} stray line(s) before the first yaml key", stacklevel=3)
        return yaml.safe_load("\n".join(lines[start:]))


def parse_cameras(doc: Any, source: str, error: type[Exception] = CalibrationError) -> dict[str, CameraCalib]:
    """The ``camN`` entries of a parsed camchain document."""
    if not isinstance(doc, dict):
        raise error(f"{source}: not a camchain yaml (top level is not a mapping)")
    cams = {}
    for key in sorted(k for k in doc if isinstance(k, str) and k.startswith("cam") and k[3:].isdigit()):
        c = doc[key]
        if not isinstance(c, dict):
            raise error(f"{source}: calibration key {key} is not a mapping")
        w = f"{source}: {key}"

        def opt(k: str, fn, c=c, w=w):
            return fn(c[k], f"{w}.{k}", error) if c.get(k) is not None else None

        res = opt("resolution", lambda v, ww, e: tuple(int(x) for x in matrix(v, (2,), ww, e)))
        cams[key] = CameraCalib(
            name=key,
            source=source,
            camera_model=c.get("camera_model"),
            distortion_model=c.get("distortion_model"),
            distortion_coeffs=opt(
                "distortion_coeffs", lambda v, ww, e: matrix(v, (len(np.ravel(v)),), ww, e)
            ),
            intrinsics=opt("intrinsics", lambda v, ww, e: matrix(v, (4,), ww, e)),
            resolution=res,
            rectification_matrix=opt("rectification_matrix", lambda v, ww, e: matrix(v, (3, 3), ww, e)),
            projection_matrix=opt("projection_matrix", lambda v, ww, e: matrix(v, (3, 4), ww, e)),
            T_cam_imu=opt("T_cam_imu", rigid),
            T_cn_cnm1=opt("T_cn_cnm1", rigid),
            error=error,
        )
    return cams


def camchain_doc(cams: dict[str, dict[str, Any]]) -> str:
    """A camchain yaml text from plain camera entries (``cam0: {camera_model: pinhole, ...}``; numpy
    arrays as nested lists): what Kalibr writes, for the synthetic fixtures."""

    def plain(v: Any) -> Any:
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [plain(x) for x in v]
        return v

    return yaml.safe_dump(plain(cams), sort_keys=False, default_flow_style=None)
