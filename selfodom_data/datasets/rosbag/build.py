"""A recording (ROS bag) -> one shard store (grey, C = 1). Details and choices: ``docs/own_data.md``.

The dataset half of a build (the runner owns the writer, its threads and the commit). Per bag:

- topics and calibration from the rig file (:mod:`.rig`); every stamp on the clock it names (``header``
  or ``bag``), in seconds;
- frames: every camera image at its own stamp (the image clock, as MVSEC's), inside the ground-truth
  span when there is ground truth; the image undistorted (Kalibr ``radtan`` or ``equidistant``) onto the
  output grid with the camera's own intrinsics scaled to it;
- ``lidar_depth``: the nearest LIDAR scan within ``depth_tolerance_s`` (else none), moved to the frame
  time through the ground-truth pose (without ground truth: as it is, and the store says so) and
  projected into the camera (pixel-centre convention, nearest wins); or none;
- ``imu``: resampled to ``m`` samples per frame interval; ``T_cam_imu`` from the calibration;
- ``pose``: the ground truth (PoseStamped, Odometry or tf) moved to the camera and re-based on the first
  frame; without ground truth the identity (the store trains; evaluation needs poses);
- windows by time (no image step above ``window_gap_periods`` x the median period).

The store records its raw source (``raw_source`` = ``rosbag/<sequence>``, ``raw_unit`` = ``s``) and its
metric reference (``depth_reference``), and nothing that depends on the container: a ROS1 bag and the same
recording as mcap build byte-identical stores.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selfodom_data.build import Job, SequenceResult, run_build
from selfodom_data.clocks import median_rate_hz, nearest_within
from selfodom_data.datasets.base import SequencePlan
from selfodom_data.frame_table import image_clock_table
from selfodom_data.geometry import inside_span, interpolate_poses, inverse, scale_intrinsics
from selfodom_data.manifest import Manifest, load_manifest
from selfodom_data.projection import project_to_depth
from selfodom_data.shards import ShardStore
from selfodom_data.shards.leakage import RawUse
from selfodom_data.undistort import distortion_model, rectify_image, undistort_rectify_maps

from .facts import DATASET
from .messages import (
    CAMERA_TYPES,
    GT_TYPES,
    IMU,
    POINTCLOUD,
    TF,
    MessageError,
    grey_image,
    gt_poses,
    imu_row,
    points_xyz,
)
from .reader import Bag, check_bag_path, check_increasing, sequence_name
from .rig import Rig, RosbagError, load_rig

NO_GT = "none (no ground truth: identity poses; the store trains, evaluation needs poses)"


@dataclass(frozen=True, kw_only=True)
class RosbagJob(Job):
    """Everything one worker needs to build one recording (picklable)."""

    dataset: str = DATASET
    bag: str
    rig: str
    width: int
    height: int
    window: int = 5
    stride: int = 1
    imu_samples: int = 11
    config: dict[str, Any] = field(default_factory=dict)  # the manifest's section of this dataset

    def planned_use(self) -> RawUse | None:
        """The whole recording (frame times; unknown until read)."""
        label = f"{self.dataset}/{self.sequence} (to be built at {self.store})"
        return RawUse(label, self.split, f"{DATASET}/{self.sequence}", 0.0, math.inf, "s", planned=True)


def _info(
    depth: str, gt: str, rate: float | None, no_pose: int, no_depth: int, imu_bad: int
) -> dict[str, Any]:
    return {
        "depth": depth,
        "ground_truth": gt,
        "frame_rate_hz": round(rate, 2) if rate else "",
        "dropped_no_pose": no_pose,
        "no_depth": no_depth,
        "imu_invalid": imu_bad,
    }


def read_ground_truth(bag: Bag, rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth stamps (s) and ``T_world_imu`` (G,4,4) (``T_world_gt @ inv(T_imu_gt)``)."""
    assert rig.gt_topic is not None
    gtype = bag.topics[rig.gt_topic]
    if gtype == TF and not (rig.gt_parent and rig.gt_child):
        raise RosbagError(f"{rig.path}: ground_truth on {rig.gt_topic} (tf) needs parent: and child: frames")
    ts, Ts = [], []
    for t_bag, i, msg in bag.messages(rig.gt_topic):
        try:
            for t_hdr, T in gt_poses(msg, gtype, rig.gt_parent, rig.gt_child):
                ts.append(t_bag if rig.stamps == "bag" else t_hdr)
                Ts.append(T)
        except MessageError as e:
            raise RosbagError(f"{bag.path}: {rig.gt_topic}: message {i + 1}: {e}") from None
    if len(ts) < 2:
        what = f" {rig.gt_parent} -> {rig.gt_child}" if gtype == TF else ""
        raise RosbagError(
            f"{bag.path}: {rig.gt_topic}: {len(ts)} ground-truth pose(s){what}, need at least 2"
        )
    t = np.asarray(ts, dtype=np.int64)
    check_increasing(t, f"{bag.path}: {rig.gt_topic}", rig.stamps)
    return t / 1e9, np.stack(Ts) @ inverse(rig.T_imu_gt)[None]


class _Stream:
    """Messages of one topic read forward only (the runner's reader thread asks for increasing indices)."""

    def __init__(self, bag: Bag, topic: str):
        self.it: Iterator[tuple[int, int, Any]] = bag.messages(topic, fresh=True)
        self.index, self.msg = -1, None

    def at(self, index: int) -> Any:
        while self.index < index:
            _, self.index, self.msg = next(self.it)
        return self.msg


def open_sequence(job: RosbagJob) -> SequencePlan:
    """Plan one store; raises :class:`RosbagError` on bad input (nothing written; the bag is closed)."""
    rig = load_rig(job.rig)
    bag = Bag(job.bag)
    try:
        return _plan(job, rig, bag)
    except BaseException:
        bag.close()
        raise


def _plan(job: RosbagJob, rig: Rig, bag: Bag) -> SequencePlan:
    cfg = job.config
    ctype = bag.require(rig.camera_topic, CAMERA_TYPES, "camera", rig.path)
    bag.require(rig.imu_topic, (IMU,), "imu", rig.path)
    if rig.lidar_topic:
        bag.require(rig.lidar_topic, (POINTCLOUD,), "lidar", rig.path)
    if rig.gt_topic:
        bag.require(rig.gt_topic, GT_TYPES, "ground truth", rig.path)
    t_img_ns, _ = bag.series(rig.camera_topic, rig.stamps, lambda m: None)
    t_imu_ns, rows = bag.series(rig.imu_topic, rig.stamps, imu_row, strict=False)
    t_img, t_imu = t_img_ns / 1e9, t_imu_ns / 1e9
    if len(t_img) < 2 or len(t_imu) < 2:
        topic = rig.camera_topic if len(t_img) < 2 else rig.imu_topic
        raise RosbagError(f"{bag.path}: {topic}: {min(len(t_img), len(t_imu))} message(s), need at least 2")
    t_scan = None
    if rig.depth == "lidar" and rig.lidar_topic:
        t_scan = bag.series(rig.lidar_topic, rig.stamps, lambda m: None)[0] / 1e9
    gt_t, T_world_imu = read_ground_truth(bag, rig) if rig.gt_topic else (None, None)
    has_pose = inside_span(gt_t, t_img) if gt_t is not None else np.ones(len(t_img), bool)
    idx = np.flatnonzero(has_pose)
    if len(idx) < 2:
        raise RosbagError(
            f"{bag.path}: {rig.gt_topic}: {len(idx)} camera image(s) inside the ground-truth span "
            f"(images {t_img[0]:.3f}..{t_img[-1]:.3f} s, ground truth {gt_t[0]:.3f}..{gt_t[-1]:.3f} s)"  # type: ignore[index]
        )
    t_f = t_img[idx]
    cam = rig.camera
    w0, h0 = cam.require("resolution")
    W, H = job.width, job.height
    K_out = scale_intrinsics(cam.K, W / w0, H / h0)
    T_ci = cam.require("T_cam_imu")
    table, gap = image_clock_table(
        t_f,
        idx,
        K=K_out,
        T_cam_imu=T_ci,
        imu_t=t_imu,
        imu=np.asarray(rows, dtype=np.float64),
        imu_samples=job.imu_samples,
        imu_max_gap=float(cfg["imu_max_gap_s"]),
        window=job.window,
        stride=job.stride,
        gap_periods=float(cfg["window_gap_periods"]),
        gt_t=gt_t,
        T_world_body=T_world_imu,
    )
    maps = undistort_rectify_maps(cam, np.eye(3), K_out, W, H)
    n = len(idx)
    # -- LIDAR: the nearest scan, moved to the frame time through the ground truth
    tol = float(cfg["depth_tolerance_s"])
    scan_j = np.full(n, -1, dtype=np.int64)
    motion = np.repeat(np.eye(4)[None], n, axis=0)
    offsets = np.zeros(0)
    if t_scan is not None:
        j, ok = nearest_within(t_scan, t_f, tol)
        if gt_t is not None:
            ok &= inside_span(gt_t, t_scan[j]) if len(t_scan) else ok
        scan_j = np.where(ok, j, -1)
        offsets = np.abs(t_scan[j[ok]] - t_f[ok]) if len(t_scan) else offsets
        if gt_t is not None and ok.any():
            T_wc = interpolate_poses(gt_t, T_world_imu, t_f[ok]) @ inverse(T_ci)[None]  # type: ignore[arg-type]
            T_ws = interpolate_poses(gt_t, T_world_imu, t_scan[j[ok]]) @ inverse(T_ci)[None]  # type: ignore[arg-type]
            motion[ok] = inverse(T_wc) @ T_ws
    T_cam_lidar = rig.T_cam_lidar if rig.T_cam_lidar is not None else np.eye(4)
    gt_text = rig.gt_topic or NO_GT
    if t_scan is None:
        reference, motion_text = (
            "none: no metric reference (label with a metric depth model, --eps-mode none)",
            "",
        )
    else:
        reference = (
            f"lidar: {rig.lidar_topic}, the nearest scan within {tol * 1e3:.0f} ms, projected into the camera"
        )
        motion_text = (
            "the scan moved rigidly to the frame time through the ground-truth pose (no deskew within a spin)"
            if gt_t is not None
            else "none: no ground truth, the scan is used at its own time"
        )
    attrs = {
        "source": DATASET,
        "split": job.split,
        "camera": f"{rig.camera_topic} (undistorted)",
        "imu_source": rig.imu_topic,
        "timestamp_source": f"{rig.camera_topic} ({rig.stamps} stamps)",
        "pose_source": gt_text,
        "window_length": job.window,
        "window_stride": job.stride,
        "raw_source": f"{DATASET}/{job.sequence}",
        "raw_unit": "s",
        "clock": "image",
        "stamps": rig.stamps,
        "camera_message": ctype,
        "lidar_source": rig.lidar_topic if t_scan is not None else "none",
        "depth_reference": reference,
        "depth_motion": motion_text,
        "depth_tolerance_s": tol,
        "depth_time_offset_max_s": float(offsets.max()) if len(offsets) else None,
        "T_cam_lidar": T_cam_lidar if t_scan is not None else None,
        "has_ground_truth": gt_t is not None,
        "rig_file": rig.path.name,
        "calibration": f"{Path(cam.source).name}:{cam.name}",
        "rectification": f"cv2 {distortion_model(cam)} undistortion, no rotation (R = I); pose, T_cam_imu, "
        "intrinsics and lidar_depth in the camera frame",
        "source_size": [int(w0), int(h0)],
        "frame_rate_hz": median_rate_hz(t_f),
        "window_max_gap_s": gap,
        "imu_max_gap_s": float(cfg["imu_max_gap_s"]),
        "imu_columns": ["ax", "ay", "az", "wx", "wy", "wz"],
        "candidates": int(len(t_img)),
        "dropped_no_pose": int((~has_pose).sum()),
        "timestamp_clock": f"seconds ({rig.stamps} stamps / 1e9)",
    }
    images = _Stream(bag, rig.camera_topic)
    scans = _Stream(bag, rig.lidar_topic) if t_scan is not None and rig.lidar_topic else None
    last: dict[int, np.ndarray] = {}

    def read_frame(k: int) -> tuple[np.ndarray, np.ndarray | None]:
        i = int(idx[k])
        try:
            img = grey_image(images.at(i), ctype)
        except MessageError as e:
            raise RosbagError(f"{bag.path}: {rig.camera_topic}: message {i + 1}: {e}") from None
        if img.shape != (h0, w0):
            raise RosbagError(
                f"{bag.path}: {rig.camera_topic}: image {i + 1} is {img.shape[1]}x{img.shape[0]}, "
                f"{Path(cam.source).name} {cam.name}.resolution is {w0}x{h0}"
            )
        j = int(scan_j[k])
        if scans is None or j < 0:
            return img, None
        if j not in last:
            try:
                last.clear()
                last[j] = points_xyz(scans.at(j))
            except MessageError as e:
                raise RosbagError(f"{bag.path}: {rig.lidar_topic}: message {j + 1}: {e}") from None
        return img, last[j]

    def make_frame(k: int, raw: tuple[np.ndarray, np.ndarray | None]) -> tuple[np.ndarray, np.ndarray]:
        img, pts = raw
        image = rectify_image(img, *maps)[..., None]
        if pts is None:
            return image, np.zeros((H, W), dtype=np.float32)
        T = motion[k] @ T_cam_lidar
        return image, project_to_depth(pts @ T[:3, :3].T + T[:3, 3], K_out, H, W, one_based=False)

    info = _info(
        "lidar" if t_scan is not None else "none",
        "yes" if gt_t is not None else "none",
        median_rate_hz(t_f),
        int((~has_pose).sum()),
        int((scan_j < 0).sum()) if t_scan is not None else 0,
        int((~table["imu_valid"]).sum()),
    )
    notes = [] if gt_t is not None else [f"{bag.path.name}: {NO_GT}"]
    if t_scan is None:
        notes.append("no metric reference (no lidar): label with a metric depth model and --eps-mode none")

    def finish(depth_px: np.ndarray) -> dict[str, Any]:
        if t_scan is not None and not depth_px.any():
            raise RosbagError(
                f"{bag.path}: {rig.lidar_topic}: no LIDAR point lands in the camera in any of the {n} frames "
                f"(check lidar.T_cam_lidar in {rig.path.name})"
            )
        return {"depth_pixels_median": float(np.median(depth_px)), "warnings": list(notes)}

    return SequencePlan(
        n_frames=n,
        height=H,
        width=W,
        channels=1,
        imu_samples=job.imu_samples,
        attrs=attrs,
        table=table,
        read_frame=read_frame,
        make_frame=make_frame,
        finish=finish,
        close=bag.close,
        info=info,
        warnings=notes,
    )


def describe_store(job: RosbagJob, store: ShardStore) -> SequenceResult:
    """The summary row of an already complete store."""
    a = store.attrs
    return SequenceResult(
        DATASET,
        job.sequence,
        a.get("split", job.split),
        frames=store.n_frames,
        windows=int(store.array("window_start").shape[0]),
        path=str(store.path),
        info=_info(
            "none" if a.get("lidar_source") == "none" else "lidar",
            "yes" if a.get("has_ground_truth") else "none",
            a.get("frame_rate_hz"),
            int(a.get("dropped_no_pose", 0)),
            0,
            0,
        ),
    )


def plan_jobs(
    bags: Sequence[str | Path],
    out: str | Path,
    *,
    rig: str | Path,
    sequences: Sequence[str] | None = None,
    split: str = "train",
    width: int | None = None,
    height: int | None = None,
    overwrite: bool = False,
    manifest: Manifest | None = None,
) -> list[RosbagJob]:
    """One job per bag (sequence id: ``sequences[i]`` or the bag's stem), all with the rig file ``rig``
    and ``split``; the output size: ``width``/``height``, else the rig file's, else the manifest's."""
    mf = manifest or load_manifest()
    if not bags:
        raise RosbagError("no bag given")
    r = load_rig(rig)  # fail fast: the rig file and its calibration
    paths = [check_bag_path(b) for b in bags]
    names = list(sequences) if sequences else [sequence_name(p) for p in paths]
    if len(names) != len(paths):
        raise RosbagError(f"{len(paths)} bags but {len(names)} --sequence names")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise RosbagError(
            f"{paths[names.index(dup[0])]}: two bags would build sequence {dup[0]} (use --sequence)"
        )
    ow, oh = r.output or mf.output_size(DATASET)
    W, H = int(width or ow), int(height or oh)
    if W < 8 or H < 8:
        raise ValueError(f"output size {W}x{H} too small")
    d = mf.defaults()
    return [
        RosbagJob(
            sequence=n,
            split=split,
            out=str(out),
            overwrite=overwrite,
            bag=str(p),
            rig=str(r.path),
            width=W,
            height=H,
            window=d["window_length"],
            stride=d["window_stride"],
            imu_samples=d["imu_samples_per_interval"],
            config=mf.section(DATASET),
        )
        for n, p in zip(names, paths, strict=True)
    ]


def build_rosbag(
    bags: Sequence[str | Path],
    out: str | Path,
    *,
    rig: str | Path,
    sequences: Sequence[str] | None = None,
    split: str = "train",
    width: int | None = None,
    height: int | None = None,
    depth_model: str | Path | None = None,
    overwrite: bool = False,
    workers: int = 1,
    progress: bool = True,
    summary: bool = True,
    label_kwargs: dict[str, Any] | None = None,
    manifest: Manifest | None = None,
    allow_leakage: bool = False,
) -> list[SequenceResult]:
    """Build one store per bag under ``out`` (``SHARDS/rosbag/<sequence>.zarr``); see the module
    docstring. ``depth_model``: label each built store afterwards (``label_kwargs``)."""
    mf = manifest or load_manifest()
    jobs = plan_jobs(
        bags,
        out,
        rig=rig,
        sequences=sequences,
        split=split,
        width=width,
        height=height,
        overwrite=overwrite,
        manifest=mf,
    )
    return run_build(
        jobs,
        out,
        workers=workers,
        overwrite=overwrite,
        depth_model=depth_model,
        label_kwargs=label_kwargs,
        progress=progress,
        summary=summary,
        leakage_reference=mf.split_ranges(),
        allow_leakage=allow_leakage,
    )
