"""The rig file (``rig.yaml``): which topics a recording has, its calibration and which clock to trust.

::

    calibration: camchain-imucam.yaml   # Kalibr camchain (relative to this file); the camera's T_cam_imu
    camera: {topic: /cam0/image_raw, calib: cam0}   # sensor_msgs/Image or sensor_msgs/CompressedImage
    imu: {topic: /imu0}                             # sensor_msgs/Imu (in the IMU frame of T_cam_imu)
    lidar:                                          # optional: sensor_msgs/PointCloud2 (float32 x y z)
      topic: /velodyne_points
      T_cam_lidar: [[...], [...], [...], [0, 0, 0, 1]]   # LIDAR -> the (raw) camera, metres
    ground_truth:                                   # optional: geometry_msgs/PoseStamped, nav_msgs/Odometry
      topic: /ground_truth/pose                     #   or tf2_msgs/TFMessage (then parent: and child: frames)
      T_imu_gt: identity                            # the tracked frame -> IMU (default: it is the IMU)
    stamps: header                                  # header: message header stamps; bag: receive time
    depth: lidar                                    # lidar | none (default: lidar when a lidar is given)
    output: {width: 376, height: 240}               # optional (default: the manifest's rosbag.output_size)

Frames: ``T_a_b`` maps b-frame points to frame a (metres). Every problem raises :class:`RosbagError`
naming the rig file and the key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from selfodom_data.kalibr import CameraCalib, parse_cameras, parse_yaml, rigid

STAMPS = ("header", "bag")
DEPTHS = ("lidar", "none")


class RosbagError(ValueError):
    """Bad ROS bag or rig input. The message is one line naming the file and what is wrong."""


@dataclass(frozen=True)
class Rig:
    """A parsed rig file (see the module docstring)."""

    path: Path
    camera_topic: str
    camera: CameraCalib
    imu_topic: str
    lidar_topic: str | None
    T_cam_lidar: np.ndarray | None
    gt_topic: str | None
    gt_parent: str | None
    gt_child: str | None
    T_imu_gt: np.ndarray
    stamps: str
    depth: str
    output: tuple[int, int] | None  # (width, height)

    @property
    def has_ground_truth(self) -> bool:
        return self.gt_topic is not None


def _topic(doc: dict[str, Any], key: str, path: Path, required: bool) -> dict[str, Any] | None:
    v = doc.get(key)
    if v is None:
        if required:
            raise RosbagError(f"{path}: key {key} missing (a mapping with a topic)")
        return None
    if isinstance(v, str):
        v = {"topic": v}
    if not isinstance(v, dict) or not isinstance(v.get("topic"), str) or not v["topic"]:
        raise RosbagError(f"{path}: {key}.topic missing (e.g. {key}: {{topic: /{key}}})")
    return v


def load_rig(path: str | Path) -> Rig:
    """Read and check a rig file and the Kalibr calibration it names."""
    p = Path(path)
    if not p.is_file():
        raise RosbagError(f"{p}: rig file not found")
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        raise RosbagError(f"{p}: not valid yaml ({str(e).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise RosbagError(f"{p}: not a rig file (top level is not a mapping)")
    cam = _topic(doc, "camera", p, True)
    imu = _topic(doc, "imu", p, True)
    lidar = _topic(doc, "lidar", p, False)
    gt = _topic(doc, "ground_truth", p, False)
    assert cam is not None and imu is not None
    calib_key = doc.get("calibration")
    if not isinstance(calib_key, str):
        raise RosbagError(f"{p}: key calibration missing (the Kalibr camchain-imucam.yaml)")
    cpath = (p.parent / calib_key).resolve() if not Path(calib_key).is_absolute() else Path(calib_key)
    if not cpath.is_file():
        raise RosbagError(f"{p}: calibration {cpath} not found")
    cams = parse_cameras(
        parse_yaml(cpath.read_text(encoding="utf-8"), str(cpath), RosbagError), str(cpath), RosbagError
    )
    name = str(cam.get("calib", "cam0"))
    if name not in cams:
        raise RosbagError(f"{cpath}: calibration key {name} missing (cameras: {', '.join(cams) or 'none'})")
    camera = cams[name]
    camera.require("T_cam_imu")
    camera.require("intrinsics")
    camera.require("resolution")
    T_cl = None
    if lidar is not None:
        if lidar.get("T_cam_lidar") is None:
            raise RosbagError(f"{p}: lidar.T_cam_lidar missing (LIDAR -> camera, 4x4)")
        T_cl = rigid(lidar["T_cam_lidar"], f"{p}: lidar.T_cam_lidar", RosbagError)
    T_ig = np.eye(4)
    if gt is not None and gt.get("T_imu_gt") not in (None, "identity"):
        T_ig = rigid(gt["T_imu_gt"], f"{p}: ground_truth.T_imu_gt", RosbagError)
    stamps = str(doc.get("stamps", "header"))
    if stamps not in STAMPS:
        raise RosbagError(f"{p}: stamps is {stamps!r}; expected one of {', '.join(STAMPS)}")
    depth = str(doc.get("depth", "lidar" if lidar is not None else "none"))
    if depth not in DEPTHS:
        raise RosbagError(f"{p}: depth is {depth!r}; expected one of {', '.join(DEPTHS)}")
    if depth == "lidar" and lidar is None:
        raise RosbagError(f"{p}: depth is lidar but no lidar topic is given")
    out = doc.get("output")
    size = None
    if out is not None:
        try:
            size = (int(out["width"]), int(out["height"]))
        except (TypeError, KeyError, ValueError):
            raise RosbagError(f"{p}: output must be {{width: W, height: H}}") from None
    return Rig(
        path=p,
        camera_topic=cam["topic"],
        camera=camera,
        imu_topic=imu["topic"],
        lidar_topic=lidar["topic"] if lidar else None,
        T_cam_lidar=T_cl,
        gt_topic=gt["topic"] if gt else None,
        gt_parent=str(gt["parent"]) if gt and gt.get("parent") else None,
        gt_child=str(gt["child"]) if gt and gt.get("child") else None,
        T_imu_gt=T_ig,
        stamps=stamps,
        depth=depth,
        output=size,
    )
