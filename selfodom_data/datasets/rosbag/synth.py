"""A synthetic recording as ROS bags, from the synthetic rig (:mod:`selfodom_data.synth.rig`), exact truth.

Writes ``<out>/<name>.bag`` (ROS1), ``<out>/mcap/<name>/`` (ROS2, mcap storage) and optionally
``<out>/db3/<name>/`` (ROS2, sqlite3) through ``rosbags``' writers, the same messages in each:

- ``/cam0/image_raw``: ``sensor_msgs/Image`` mono8 (``compressed``: ``/cam0/image_raw/compressed``,
  ``sensor_msgs/CompressedImage`` png), 20 Hz, raw (distorted) grey;
- ``/imu0``: ``sensor_msgs/Imu``, 200 Hz, exact readings in the IMU frame;
- ``/velodyne_points``: ``sensor_msgs/PointCloud2`` (float32 x y z intensity), 10 Hz (``lidar``);
- ground truth of the IMU frame at 200 Hz: ``/ground_truth/pose`` (``geometry_msgs/PoseStamped``),
  ``/ground_truth/odom`` (``nav_msgs/Odometry``) or ``/tf`` (``world`` -> ``imu``), or none.

Receive times (the bag clock) lag the header stamps by a transport latency per topic (images 15 ms +- 3,
LIDAR 30 ms, IMU 2 ms, ground truth 5 ms), so the clock choice of the rig file matters. Also written:
``camchain-imucam.yaml`` (Kalibr: cam0 with ``T_cam_imu``), ``rig.yaml`` (the topics, ``T_cam_lidar``) and
``synth_truth/<name>.npz`` (every array of ``RigRecording.truth``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from selfodom_data.geometry import inverse, quat_xyzw_from_R
from selfodom_data.kalibr import camchain_doc
from selfodom_data.synth.rig import RigRecording, record, stamps_ns

FORMATS = ("ros1", "mcap", "db3")
GROUND_TRUTH = ("pose", "odometry", "tf", "none")
LATENCY_NS = {"image": 15_000_000, "imu": 2_000_000, "lidar": 30_000_000, "gt": 5_000_000}
TOPICS = {
    "image": "/cam0/image_raw",
    "compressed": "/cam0/image_raw/compressed",
    "imu": "/imu0",
    "lidar": "/velodyne_points",
    "pose": "/ground_truth/pose",
    "odometry": "/ground_truth/odom",
    "tf": "/tf",
}


def _messages(rec: RigRecording, ts: Any, compressed: bool, gt: str) -> list[tuple[int, str, str, Any]]:
    """``(bag time ns, topic, msgtype, message)`` of the recording for the typestore ``ts``, in bag order."""
    import cv2

    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    ros1 = "seq" in Header.__dataclass_fields__

    def header(ns: int, frame: str) -> Any:
        stamp = Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
        return Header(seq=0, stamp=stamp, frame_id=frame) if ros1 else Header(stamp=stamp, frame_id=frame)

    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    P, Pose = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Pose"]

    def quat(R: np.ndarray) -> Any:
        x, y, z, w = (float(v) for v in quat_xyzw_from_R(R))
        return Q(x=x, y=y, z=z, w=w)

    out: list[tuple[int, str, str, Any]] = []
    rng = np.random.default_rng(np.random.SeedSequence([rec.seed, 404]))
    for ns, img in zip(stamps_ns(rec.t_cam), rec.images["cam0"], strict=True):
        lag = LATENCY_NS["image"] + int(rng.integers(-3_000_000, 3_000_000))
        if compressed:
            ok, buf = cv2.imencode(".png", img)
            msg = T["sensor_msgs/msg/CompressedImage"](
                header=header(ns, "cam0"), format="mono8; png compressed", data=buf.ravel().astype(np.uint8)
            )
            out.append((int(ns) + lag, TOPICS["compressed"], "sensor_msgs/msg/CompressedImage", msg))
        else:
            h, w = img.shape
            msg = T["sensor_msgs/msg/Image"](
                header=header(ns, "cam0"), height=h, width=w, encoding="mono8", is_bigendian=0, step=w,
                data=img.ravel().copy(),
            )  # fmt: skip
            out.append((int(ns) + lag, TOPICS["image"], "sensor_msgs/msg/Image", msg))
    cov = np.zeros(9, dtype=np.float64)
    no_orientation = cov.copy()
    no_orientation[0] = -1.0
    for ns, row in zip(stamps_ns(rec.t_imu), rec.imu, strict=True):
        msg = T["sensor_msgs/msg/Imu"](
            header=header(ns, "imu"),
            orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=no_orientation,
            angular_velocity=V3(x=float(row[3]), y=float(row[4]), z=float(row[5])),
            angular_velocity_covariance=cov,
            linear_acceleration=V3(x=float(row[0]), y=float(row[1]), z=float(row[2])),
            linear_acceleration_covariance=cov,
        )
        out.append((int(ns) + LATENCY_NS["imu"], TOPICS["imu"], "sensor_msgs/msg/Imu", msg))
    PF = T["sensor_msgs/msg/PointField"]
    fields = [
        PF(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(("x", "y", "z", "intensity"))
    ]
    for ns, pts in zip(stamps_ns(rec.t_lidar), rec.scans, strict=True):
        data = np.ascontiguousarray(pts, dtype="<f4").view(np.uint8).ravel()
        msg = T["sensor_msgs/msg/PointCloud2"](
            header=header(ns, "velodyne"), height=1, width=len(pts), fields=fields, is_bigendian=False,
            point_step=16, row_step=16 * len(pts), data=data, is_dense=True,
        )  # fmt: skip
        out.append((int(ns) + LATENCY_NS["lidar"], TOPICS["lidar"], "sensor_msgs/msg/PointCloud2", msg))
    for ns, Tw in zip(stamps_ns(rec.t_gt), rec.T_world_imu_gt, strict=True):
        p = P(x=float(Tw[0, 3]), y=float(Tw[1, 3]), z=float(Tw[2, 3]))
        t_bag = int(ns) + LATENCY_NS["gt"]
        if gt == "pose":
            msg = T["geometry_msgs/msg/PoseStamped"](
                header=header(ns, "world"), pose=Pose(position=p, orientation=quat(Tw[:3, :3]))
            )
            out.append((t_bag, TOPICS["pose"], "geometry_msgs/msg/PoseStamped", msg))
        elif gt == "odometry":
            PwC, TwC = T["geometry_msgs/msg/PoseWithCovariance"], T["geometry_msgs/msg/TwistWithCovariance"]
            Tw_ = T["geometry_msgs/msg/Twist"](
                linear=V3(x=0.0, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)
            )
            msg = T["nav_msgs/msg/Odometry"](
                header=header(ns, "world"),
                child_frame_id="imu",
                pose=PwC(pose=Pose(position=p, orientation=quat(Tw[:3, :3])), covariance=np.zeros(36)),
                twist=TwC(twist=Tw_, covariance=np.zeros(36)),
            )
            out.append((t_bag, TOPICS["odometry"], "nav_msgs/msg/Odometry", msg))
        elif gt == "tf":
            tr = T["geometry_msgs/msg/Transform"](
                translation=V3(x=p.x, y=p.y, z=p.z), rotation=quat(Tw[:3, :3])
            )
            ts_ = T["geometry_msgs/msg/TransformStamped"](
                header=header(ns, "world"), child_frame_id="imu", transform=tr
            )
            out.append(
                (t_bag, TOPICS["tf"], "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[ts_]))
            )
    out.sort(key=lambda m: m[0])
    return out


def write_bag(
    path: Path,
    fmt: str,
    rec: RigRecording,
    *,
    compressed: bool = False,
    gt: str = "pose",
    edit: Callable[[list[tuple[int, str, str, Any]]], None] | None = None,
) -> Path:
    """One bag of ``fmt`` (``ros1``: ``path`` is the .bag file; ``mcap`` / ``db3``: the ROS2 bag folder).
    ``edit``: changes the ``(bag time ns, topic, msgtype, message)`` list in place before it is written
    (the bad-input tests use it)."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = fmt == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    msgs = _messages(rec, ts, compressed, gt)
    if edit is not None:
        edit(msgs)
    path.parent.mkdir(parents=True, exist_ok=True)
    if ros1:
        from rosbags.rosbag1 import Writer as Writer1

        w1 = Writer1(path)
        w1.open()
        writer: Any = w1
    else:
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
        w2 = Writer2(path, version=9, storage_plugin=plugin)
        w2.open()
        writer = w2
    cons: dict[str, Any] = {}
    try:
        for t, topic, mtype, msg in msgs:
            if topic not in cons:
                cons[topic] = writer.add_connection(topic, mtype, typestore=ts)
            data = ts.serialize_ros1(msg, mtype) if ros1 else ts.serialize_cdr(msg, mtype)
            writer.write(cons[topic], t, data)
    finally:
        writer.close()
    return path


def rig_doc(rec: RigRecording, *, compressed: bool, gt: str) -> dict[str, Any]:
    """The rig file of the synthetic recording."""
    cam = rec.cameras["cam0"]
    doc: dict[str, Any] = {
        "calibration": "camchain-imucam.yaml",
        "camera": {"topic": TOPICS["compressed" if compressed else "image"], "calib": "cam0"},
        "imu": {"topic": TOPICS["imu"]},
    }
    if rec.scans:
        T_cam_lidar = cam.require("T_cam_imu") @ rec.T_imu_lidar
        doc["lidar"] = {"topic": TOPICS["lidar"], "T_cam_lidar": T_cam_lidar.tolist()}
    if gt != "none":
        doc["ground_truth"] = {"topic": TOPICS[gt]}
        if gt == "tf":
            doc["ground_truth"].update(parent="world", child="imu")
    doc["stamps"] = "header"
    return doc


def write_rosbag(
    out: str | Path,
    name: str = "synth",
    *,
    n_frames: int = 20,
    seed: int = 0,
    scale: float = 0.5,
    camera_model: str = "radtan",
    formats: tuple[str, ...] = ("ros1", "mcap"),
    compressed: bool = False,
    gt: str = "pose",
    lidar: bool = True,
    recording: RigRecording | None = None,
) -> list[Path]:
    """Render (or take ``recording``) and write the bags, the calibration, the rig file and the truth;
    returns the bag paths (see the module docstring)."""
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ValueError(f"formats must be among {', '.join(FORMATS)}, got {list(formats)}")
    if gt not in GROUND_TRUTH:
        raise ValueError(f"ground truth must be one of {', '.join(GROUND_TRUTH)}, got {gt!r}")
    out = Path(out)
    rec = recording or record(
        n_frames, seed=seed, scale=scale, camera_model=camera_model, lidar=lidar, stereo=False
    )
    paths = []
    for f in formats:
        p = out / f"{name}.bag" if f == "ros1" else out / f / name
        paths.append(write_bag(p, f, rec, compressed=compressed, gt=gt))
    cam = rec.cameras["cam0"]
    w, h = cam.require("resolution")
    chain = {
        "cam0": {
            "camera_model": "pinhole",
            "intrinsics": [float(x) for x in cam.require("intrinsics")],
            "distortion_model": str(cam.distortion_model),
            "distortion_coeffs": [float(x) for x in cam.D],
            "resolution": [int(w), int(h)],
            "T_cam_imu": cam.require("T_cam_imu").tolist(),
            "rostopic": TOPICS["compressed" if compressed else "image"],
            "timeshift_cam_imu": 0.0,
        }
    }
    (out / "camchain-imucam.yaml").write_text(camchain_doc(chain))
    (out / "rig.yaml").write_text(
        "# selfodom rig file of the synthetic recording (docs/own_data.md)\n"
        + yaml.safe_dump(rig_doc(rec, compressed=compressed, gt=gt), sort_keys=False, default_flow_style=None)
    )
    truth_dir = out / "synth_truth"
    truth_dir.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, Any] = {k: np.asarray(v) for k, v in rec.truth.items()}
    arrays["T_world_imu_gt"], arrays["T_cam_lidar"] = (
        rec.T_world_imu_gt,
        cam.require("T_cam_imu") @ rec.T_imu_lidar,
    )
    arrays["T_imu_cam0"] = inverse(cam.require("T_cam_imu"))
    np.savez_compressed(truth_dir / f"{name}.npz", **arrays)
    return paths
