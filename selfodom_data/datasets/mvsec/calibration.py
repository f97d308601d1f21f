"""MVSEC calibration: the Kalibr-style ``camchain-imucam-<scene>.yaml`` (plain or inside
``<scene>_calib.zip``), parsed by :mod:`selfodom_data.kalibr`, plus its ``T_cam0_lidar``.

Frames: ``T_cam_imu`` maps IMU-frame points to the (raw) camera frame; the yaml ``rectification_matrix`` R
maps raw-camera points to rectified-camera points (``x_rect = R x_raw``); ``projection_matrix`` P projects
rectified-camera points to rectified pixels (OpenCV convention: integer pixel coordinates are pixel
centres); ``T_cn_cnm1`` maps camera n-1 to camera n; ``T_cam0_lidar`` maps the Velodyne to cam0. Metres.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from selfodom_data.geometry import inverse
from selfodom_data.kalibr import CameraCalib, parse_cameras, parse_yaml, rigid

from .reader import MvsecError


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
        c1, c2 = self.cam("cam1"), self.cam("cam2")
        return inverse(c1.require("T_cn_cnm1")) @ inverse(c2.require("T_cn_cnm1")) @ c2.require("T_cam_imu")


def parse_calibration(text: str, source: str) -> MvsecCalibration:
    """Parse the yaml text of a camchain file (:mod:`selfodom_data.kalibr`). ``source`` names it in error
    messages. Tolerates stray text before the first top-level key (the outdoor_night file had some until
    the 2018-01-23 fix) with a warning.
    """
    doc = parse_yaml(text, source, MvsecError, first_keys=("cam0:", "T_cam0_lidar:"))
    cams = parse_cameras(doc, source, MvsecError)
    lidar = (
        rigid(doc["T_cam0_lidar"], f"{source}: T_cam0_lidar", MvsecError)
        if doc.get("T_cam0_lidar") is not None
        else None
    )
    return MvsecCalibration(source=source, cameras=cams, T_cam0_lidar_=lidar)


def load_calibration(path: str | Path, scene: str | None = None) -> MvsecCalibration:
    """Read ``camchain-imucam-<scene>.yaml`` or the ``<scene>_calib.zip`` that ships it."""
    p = Path(path)
    if not p.is_file():
        raise MvsecError(f"{p}: calibration file not found")
    if p.suffix.lower() == ".zip":
        try:
            with zipfile.ZipFile(p) as z:
                names = [
                    n
                    for n in z.namelist()
                    if Path(n).name.startswith("camchain-imucam-") and n.endswith(".yaml")
                ]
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
    cands = [
        root / name,
        root / f"{scene}_calib" / name,
        root / scene / name,
        root / f"{scene}_calib.zip",
        root / scene / f"{scene}_calib.zip",
    ]
    for c in cands:
        if c.is_file():
            return c
    raise MvsecError(f"{root / name}: calibration not found (nor {root / f'{scene}_calib.zip'})")
