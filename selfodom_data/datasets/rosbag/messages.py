"""ROS messages (as ``rosbags`` deserializes them) -> numpy. Pure functions; units as in ROS (metres,
seconds, rad/s, m/s^2). Message types use rosbags' names (``sensor_msgs/msg/Image`` for ROS1 and ROS2)."""

from __future__ import annotations

from typing import Any

import numpy as np

IMAGE, COMPRESSED = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"
IMU = "sensor_msgs/msg/Imu"
POINTCLOUD = "sensor_msgs/msg/PointCloud2"
POSE, ODOMETRY, TF = "geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Odometry", "tf2_msgs/msg/TFMessage"
CAMERA_TYPES, GT_TYPES = (IMAGE, COMPRESSED), (POSE, ODOMETRY, TF)
_FLOAT32 = 7  # sensor_msgs/PointField.FLOAT32


class MessageError(ValueError):
    """A message that cannot be read (the caller adds the bag and topic)."""


def stamp_ns(msg: Any) -> int:
    """``header.stamp`` in integer nanoseconds."""
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def grey_image(msg: Any, msgtype: str) -> np.ndarray:
    """An Image (mono8/8UC1, mono16/16UC1, rgb8, bgr8, rgba8, bgra8) or CompressedImage (jpeg, png) as an
    (H,W) uint8 grey image (colour: ITU-R BT.601 luma; 16 bit: the high byte)."""
    import cv2

    if msgtype == COMPRESSED:
        img = cv2.imdecode(np.frombuffer(bytes(msg.data), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise MessageError(f"CompressedImage ({msg.format}) does not decode")
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
        return (
            (np.asarray(img, np.uint16) >> 8).astype(np.uint8)
            if img.dtype == np.uint16
            else img.astype(np.uint8)
        )
    enc = str(msg.encoding).lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    ch = {"mono8": 1, "8uc1": 1, "mono16": 2, "16uc1": 2, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}.get(
        enc
    )
    if ch is None:
        raise MessageError(
            f"image encoding {msg.encoding!r} not supported (mono8, mono16, rgb8, bgr8, rgba8, bgra8)"
        )
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size < h * step or step < w * ch:
        raise MessageError(f"image data has {data.size} bytes, {h}x{w} {msg.encoding} needs {h * step}")
    rows = data[: h * step].reshape(h, step)[:, : w * ch]
    if ch == 2:
        big = ">" if int(msg.is_bigendian) else "<"
        return (rows.copy().view(f"{big}u2").reshape(h, w) >> 8).astype(np.uint8)
    if ch == 1:
        return np.ascontiguousarray(rows)
    img = rows.reshape(h, w, ch)
    code = {
        "rgb8": cv2.COLOR_RGB2GRAY,
        "bgr8": cv2.COLOR_BGR2GRAY,
        "rgba8": cv2.COLOR_RGBA2GRAY,
        "bgra8": cv2.COLOR_BGRA2GRAY,
    }[enc]
    return cv2.cvtColor(np.ascontiguousarray(img), code)


def imu_row(msg: Any) -> list[float]:
    """``[ax, ay, az, wx, wy, wz]`` (m/s^2, rad/s) of an Imu message."""
    a, w = msg.linear_acceleration, msg.angular_velocity
    return [float(a.x), float(a.y), float(a.z), float(w.x), float(w.y), float(w.z)]


def points_xyz(msg: Any) -> np.ndarray:
    """(P,3) float64 finite x, y, z (metres, the cloud's frame) of a PointCloud2 with float32 x, y, z."""
    fields = {f.name: f for f in msg.fields}
    missing = [k for k in "xyz" if k not in fields]
    if missing:
        raise MessageError(f"PointCloud2 has no field {missing[0]} (fields: {', '.join(fields)})")
    if any(int(fields[k].datatype) != _FLOAT32 for k in "xyz"):
        raise MessageError("PointCloud2 x, y, z must be FLOAT32")
    n, step = int(msg.height) * int(msg.width), int(msg.point_step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size < n * step:
        raise MessageError(f"PointCloud2 data has {data.size} bytes, {n} points need {n * step}")
    end = ">" if int(msg.is_bigendian) else "<"
    dt = np.dtype(
        {
            "names": list("xyz"),
            "formats": [f"{end}f4"] * 3,
            "offsets": [int(fields[k].offset) for k in "xyz"],
            "itemsize": step,
        }
    )
    rec = np.frombuffer(data[: n * step].tobytes(), dtype=dt, count=n)
    xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)
    return xyz[np.isfinite(xyz).all(axis=1)]


def _pose(p: Any, q: Any) -> np.ndarray:
    from selfodom_data.geometry import R_from_quat_xyzw

    quat = np.array([float(q.x), float(q.y), float(q.z), float(q.w)])
    nrm = float(np.linalg.norm(quat))
    if not 0.9 < nrm < 1.1:
        raise MessageError(f"orientation quaternion has norm {nrm:.3f}")
    T = np.eye(4)
    T[:3, :3] = R_from_quat_xyzw(quat / nrm)
    T[:3, 3] = [float(p.x), float(p.y), float(p.z)]
    return T


def gt_poses(msg: Any, msgtype: str, parent: str | None, child: str | None) -> list[tuple[int, np.ndarray]]:
    """``(header stamp ns, T_parent_child)`` of a PoseStamped, an Odometry or the matching transforms of a
    TFMessage (``parent`` / ``child`` frame ids)."""
    if msgtype == POSE:
        return [(stamp_ns(msg), _pose(msg.pose.position, msg.pose.orientation))]
    if msgtype == ODOMETRY:
        return [(stamp_ns(msg), _pose(msg.pose.pose.position, msg.pose.pose.orientation))]
    out = []
    for tr in msg.transforms:
        if str(tr.header.frame_id).lstrip("/") == str(parent).lstrip("/") and str(tr.child_frame_id).lstrip(
            "/"
        ) == str(child).lstrip("/"):
            out.append((stamp_ns(tr), _pose(tr.transform.translation, tr.transform.rotation)))
    return out
