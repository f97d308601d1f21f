"""EuRoC reader: one sequence in the ASL folder layout, validated.

``<seq>/mav0/{cam0,cam1,imu0,state_groundtruth_estimate0}/`` each with ``data.csv`` (first column the
timestamp in integer nanoseconds; ``#`` header) and ``sensor.yaml`` (``T_BS``: sensor -> body frame, 4x4
row-major; OpenCV's ``%YAML:1.0`` first line allowed). Cameras: ``data.csv`` = stamp, file name of
``data/<stamp>.png`` (8-bit grey); ``intrinsics`` fu fv cu cv, ``distortion_model`` radial-tangential
(or equidistant), ``distortion_coefficients``, ``resolution``. ``imu0/data.csv``: stamp, gyro xyz
(rad/s), acc xyz (m/s^2) in the IMU frame. ``state_groundtruth_estimate0/data.csv``: stamp, position xyz
(m), quaternion w x y z, velocity, biases: the pose of its sensor frame in the world. Every problem
raises :class:`EurocError` with one line ``<file>: <what is wrong>``. Seconds (stamps / 1e9), metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from selfodom_data.geometry import R_from_quat_wxyz, inverse
from selfodom_data.kalibr import CameraCalib, matrix

MAV = "mav0"
CAMERAS = ("cam0", "cam1")
IMU, GT = "imu0", "state_groundtruth_estimate0"
SYNTH_MARKER = "selfodom_synthetic.yaml"  # in mav0/: written by `selfodom-data synth euroc`


class EurocError(ValueError):
    """Bad EuRoC input. The message is one line naming the file and what is wrong."""


def sensor_dir(seq_dir: Path, sensor: str) -> Path:
    return Path(seq_dir) / MAV / sensor


def find_sequences(root: str | Path) -> dict[str, Path]:
    """Sequence name -> folder (the one holding ``mav0/``) under ``root``; ``root`` may be one itself."""
    root = Path(root)
    if not root.is_dir():
        raise EurocError(f"{root}: EuRoC root folder not found")
    if (root / MAV).is_dir():
        return {root.name: root}
    return {p.name: p for p in sorted(root.iterdir()) if (p / MAV).is_dir()}


def read_sensor_yaml(path: Path) -> dict[str, Any]:
    """A ``sensor.yaml`` as a dict, ``T_BS`` as a 4x4 array."""
    if not path.is_file():
        raise EurocError(f"{path}: sensor.yaml not found")
    text = path.read_text(encoding="utf-8")
    lines = [ln for ln in text.splitlines() if not ln.startswith("%YAML")]  # OpenCV's directive
    try:
        doc = yaml.safe_load("\n".join(lines))
    except yaml.YAMLError as e:
        raise EurocError(f"{path}: not valid yaml ({str(e).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise EurocError(f"{path}: not a sensor.yaml (top level is not a mapping)")
    tbs = doc.get("T_BS")
    if tbs is None:
        raise EurocError(f"{path}: key T_BS missing")
    data = tbs.get("data") if isinstance(tbs, dict) else tbs
    doc["T_BS"] = matrix(data, (4, 4), f"{path}: T_BS", EurocError)
    return doc


def read_csv(path: Path, n_values: int) -> tuple[np.ndarray, np.ndarray]:
    """``data.csv`` -> (stamps (N,) int64 ns, values (N, n_values) float64); the stamps must strictly
    increase."""
    if not path.is_file():
        raise EurocError(f"{path}: data.csv not found")
    stamps, rows = [], []
    with path.open(encoding="utf-8") as f:
        for i, line in enumerate(f, 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            parts = line.split(",")
            if len(parts) < 1 + n_values:
                raise EurocError(f"{path}: line {i} has {len(parts)} columns, expected {1 + n_values}")
            try:
                stamps.append(int(parts[0]))
                rows.append([float(x) for x in parts[1 : 1 + n_values]])
            except ValueError:
                raise EurocError(f"{path}: line {i} is not numbers ({line[:60]!r})") from None
    if not stamps:
        raise EurocError(f"{path}: no rows")
    ts = np.asarray(stamps, dtype=np.int64)
    check_sorted(ts, path)
    return ts, np.asarray(rows, dtype=np.float64).reshape(len(ts), n_values)


def check_sorted(ts: np.ndarray, where: Path | str) -> None:
    """Raise when the stamps do not strictly increase (names the first offending row)."""
    bad = np.flatnonzero(np.diff(ts) <= 0)
    if len(bad):
        k = int(bad[0])
        raise EurocError(
            f"{where}: timestamps not strictly increasing (row {k + 2}: {ts[k + 1]} after {ts[k]})"
        )


def read_camera_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """``camN/data.csv`` -> (stamps int64 ns, file names)."""
    if not path.is_file():
        raise EurocError(f"{path}: data.csv not found")
    stamps, names = [], []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = [p.strip() for p in line.split(",")]
        try:
            stamps.append(int(parts[0]))
            names.append(parts[1])
        except (ValueError, IndexError):
            raise EurocError(f"{path}: line {i} is not 'timestamp,filename' ({line[:60]!r})") from None
    if not stamps:
        raise EurocError(f"{path}: no images listed")
    ts = np.asarray(stamps, dtype=np.int64)
    check_sorted(ts, path)
    return ts, names


def camera_calib(name: str, doc: dict[str, Any], T_BS_imu: np.ndarray, source: Path) -> CameraCalib:
    """A camera's ``sensor.yaml`` as a Kalibr camera (``T_cam_imu = inv(T_BS_cam) @ T_BS_imu``)."""

    def need(key: str) -> Any:
        if doc.get(key) is None:
            raise EurocError(f"{source}: key {key} missing")
        return doc[key]

    res = matrix(need("resolution"), (2,), f"{source}: resolution", EurocError)
    D = np.asarray(need("distortion_coefficients"), dtype=np.float64).ravel()
    return CameraCalib(
        name=name,
        source=str(source),
        camera_model=doc.get("camera_model"),
        distortion_model=need("distortion_model"),
        distortion_coeffs=D,
        intrinsics=matrix(need("intrinsics"), (4,), f"{source}: intrinsics", EurocError),
        resolution=(int(res[0]), int(res[1])),
        rectification_matrix=None,
        projection_matrix=None,
        T_cam_imu=inverse(doc["T_BS"]) @ T_BS_imu,
        T_cn_cnm1=None,
        error=EurocError,
    )


@dataclass
class EurocSequence:
    """The metadata of one sequence (images are read per frame with :meth:`image`)."""

    name: str
    path: Path
    synthetic: bool
    cameras: dict[str, CameraCalib]
    image_t: dict[str, np.ndarray]  # camN -> stamps (s)
    image_files: dict[str, list[Path]]
    imu_t: np.ndarray  # (M,) s
    imu: np.ndarray  # (M,6) acc xyz, gyro xyz (the shard order)
    gt_t: np.ndarray  # (G,) s
    T_world_imu: np.ndarray  # (G,4,4)

    @classmethod
    def open(cls, seq_dir: str | Path, cameras: tuple[str, ...] = CAMERAS) -> EurocSequence:
        d = Path(seq_dir)
        if not (d / MAV).is_dir():
            raise EurocError(f"{d / MAV}: not an EuRoC sequence folder (no mav0/)")
        imu_yaml = read_sensor_yaml(sensor_dir(d, IMU) / "sensor.yaml")
        T_B_imu = imu_yaml["T_BS"]
        cams, t_img, files = {}, {}, {}
        for c in cameras:
            cdir = sensor_dir(d, c)
            cams[c] = camera_calib(c, read_sensor_yaml(cdir / "sensor.yaml"), T_B_imu, cdir / "sensor.yaml")
            ts, names = read_camera_list(cdir / "data.csv")
            t_img[c], files[c] = ts.astype(np.float64) / 1e9, [cdir / "data" / n for n in names]
        ts, v = read_csv(sensor_dir(d, IMU) / "data.csv", 6)
        imu = np.concatenate([v[:, 3:6], v[:, 0:3]], axis=1)  # csv: gyro then acc; shards: acc then gyro
        gt_yaml = read_sensor_yaml(sensor_dir(d, GT) / "sensor.yaml")
        gts, g = read_csv(sensor_dir(d, GT) / "data.csv", 7)
        q = g[:, 3:7]
        norm = np.linalg.norm(q, axis=1)
        if np.any(np.abs(norm - 1.0) > 1e-3):
            k = int(np.argmax(np.abs(norm - 1.0)))
            raise EurocError(f"{sensor_dir(d, GT) / 'data.csv'}: row {k + 2}: quaternion norm {norm[k]:.4f}")
        T_w_s = np.tile(np.eye(4), (len(gts), 1, 1))
        T_w_s[:, :3, :3] = R_from_quat_wxyz(q / norm[:, None])
        T_w_s[:, :3, 3] = g[:, :3]
        # ground-truth sensor frame S -> body B (gt T_BS), IMU -> body (imu T_BS): T_world_imu
        T_world_imu = T_w_s @ inverse(gt_yaml["T_BS"])[None] @ T_B_imu[None]
        return cls(
            name=d.name,
            path=d,
            synthetic=(d / MAV / SYNTH_MARKER).is_file(),
            cameras=cams,
            image_t=t_img,
            image_files=files,
            imu_t=ts.astype(np.float64) / 1e9,
            imu=imu,
            gt_t=gts.astype(np.float64) / 1e9,
            T_world_imu=T_world_imu,
        )

    def image(self, camera: str, k: int) -> np.ndarray:
        """Image ``k`` of ``camera`` (H,W) uint8; raises when missing, unreadable or of another size."""
        import cv2

        p = self.image_files[camera][k]
        if not p.is_file():
            raise EurocError(f"{p}: image listed in {p.parent.parent / 'data.csv'} not found")
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise EurocError(f"{p}: not a readable image")
        w, h = self.cameras[camera].require("resolution")
        if img.shape != (h, w):
            raise EurocError(f"{p}: image is {img.shape[1]}x{img.shape[0]}, sensor.yaml says {w}x{h}")
        return img
