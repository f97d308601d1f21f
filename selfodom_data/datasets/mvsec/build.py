"""MVSEC HDF5 -> shard stores (grey C = 1), one per sequence.

The dataset half of a build (the runner, :mod:`selfodom_data.build.runner`, owns the writer, the
read-ahead and write-behind threads, the commit): plan the jobs (:func:`plan_jobs`) and open one sequence
(:func:`open_sequence`). Per sequence (details and every choice in ``docs/mvsec.md``):

- camera (:mod:`.cameras`): the left DAVIS (``davis``, equidistant) or the left VI-Sensor (``visensor``,
  radtan), undistorted + rectified with its camchain R and P straight onto the output grid;
- frame clock (:mod:`.clocks`): ``depth`` = the GT depth stamps ``davis/left/depth_image_rect_ts`` (20 Hz),
  each taking the nearest image within half a period (dropped without one); ``image`` = every camera
  image inside the GT span at its own stamp, each taking the nearest depth sample within the tolerance
  (60 ms; dropped without one); ``auto`` picks (manifest ``mvsec.clock``); trimmed to the manifest's
  usable GT range; frames without pose coverage are dropped (counted);
- ``lidar_depth`` (:mod:`.depth`): ``depth_image_rect`` or the nearest ``velodyne/scans`` scan, moved to
  the frame time through the interpolated GT pose and projected into the stored camera (z-buffer); the
  depth clock with the DAVIS and depth images: the depth image itself (zero motion);
- ``pose``: ``davis/left/pose`` (or ``odometry``) interpolated at the frame times, moved to the stored
  camera (``T_world_cam = T_world_c0 @ inv(T_cam_c0)``) and re-based on the first frame;
- ``imu``: the camera's own IMU by default (``davis/left/imu`` 1 kHz, ``visensor/imu`` 200 Hz) via
  ``imu_sync.resample_imu``; ``T_cam_imu`` = stored camera <- IMU;
- windows: depth clock, n consecutive depth ticks (no dropped tick); image clock, n consecutive frames
  with no step above ``window_gap_periods`` x the median image period.

Atomic (``ShardWriter``), resumable (complete stores are skipped unless ``overwrite``), deterministic
(identical input -> identical bytes: no clocks, no absolute paths in the attrs).
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from selfodom_data.build import Job, SequenceResult, run_build
from selfodom_data.datasets.base import SequencePlan
from selfodom_data.geometry import change_body_frame, inside_span, interpolate_poses, inverse, rebase
from selfodom_data.imu_sync import resample_imu
from selfodom_data.manifest import Manifest, load_manifest
from selfodom_data.shards import ShardStore, compute_window_starts, compute_window_starts_by_time
from selfodom_data.shards.leakage import RawUse

from . import facts
from .calibration import find_calibration, load_calibration
from .cameras import CAMERAS, DEFAULT_IMU, DEFAULT_LIDAR, T_cam_imu, camera_setup
from .clocks import (
    CLOCKS,
    choose_clock,
    few_windows_cause,
    images_in_span,
    median_rate_hz,
    nearest_within,
    window_max_gap,
)
from .depth import SCAN_MIN_RANGE_M, depth_rect_to_output, reproject_depth, scan_depth
from .facts import DATASET, SUMMARY_COLUMNS
from .reader import MvsecError, MvsecSequence, find_sequences, scene_of
from .rectification import rectify_image

__all__ = [
    "SCAN_MIN_RANGE_M",
    "SUMMARY_COLUMNS",
    "FewWindowsWarning",
    "build_mvsec",
    "open_sequence",
    "depth_rect_to_output",
    "frame_range",
    "nearest_within",
    "plan_jobs",
    "scan_depth",
]

log = logging.getLogger(__name__)

DEPTH = "davis/left/depth_image_rect"
IMAGE = "davis/left/image_raw"
SCANS = "velodyne/scans"
SYNTH_ATTR = "selfodom_synthetic"  # root attr the synthetic writer sets; the released files have none
POSE_SOURCES = ("pose", "odometry")
IMU_SOURCES = ("davis", "visensor")
LIDAR_SOURCES = ("depth_rect", "scans")
#: Defaults of the manifest's ``mvsec.clock`` section (used where a user manifest lacks it).
CLOCK_DEFAULTS = {
    "auto_image_below": 0.9,
    "depth_tolerance_s": 0.06,
    "window_gap_periods": 1.5,
    "min_window_fraction": 0.1,
}


class FewWindowsWarning(UserWarning):
    """A sequence yields windows for fewer than ``min_window_fraction`` of its frames (names the cause)."""


@dataclass(frozen=True, kw_only=True)
class MvsecJob(Job):
    """Everything one worker needs to build one MVSEC sequence (picklable; manifest facts resolved)."""

    dataset: str = DATASET
    root: str
    width: int
    height: int
    calib: str | None = None
    camera: str = "davis"
    clock: str = "auto"
    pose_source: str = "pose"
    imu: str = "davis"
    lidar: str = "depth_rect"
    frames: str | tuple[int, int] = "manifest"
    window: int = 5
    stride: int = 1
    imu_samples: int = 11
    config: dict[str, Any] = field(default_factory=dict)  # the manifest's section of this dataset

    def planned_use(self) -> RawUse | None:
        """The recording ``<dataset>/<sequence>`` and its GT-frame range (the manifest's, all, or the
        explicit tuple)."""
        label = f"{self.dataset}/{self.sequence} (to be built at {self.store})"
        frames = self.frames
        if isinstance(frames, tuple | list):
            start, end = int(frames[0]), int(frames[1])
        elif frames == "manifest":
            entry = (self.config or {}).get("sequences", {}).get(self.sequence, {})
            start, end = int(entry.get("start", 0)), entry.get("end")
        else:
            start, end = 0, None
        src = f"{self.dataset}/{self.sequence}"
        return RawUse(label, self.split, src, start, math.inf if end is None else end, planned=True)


def _info(
    *,
    camera: str,
    clock: str,
    frame_rate_hz: float | None,
    gt_frames: int,
    candidates: int,
    no_image: int,
    no_depth: int,
    no_pose: int,
    imu_invalid: int,
) -> dict[str, Any]:
    return {
        "camera": camera,
        "clock": clock,
        "frame_rate_hz": round(frame_rate_hz, 2) if frame_rate_hz else "",
        "gt_frames": gt_frames,
        "candidates": candidates,
        "dropped_no_image": no_image,
        "dropped_no_depth": no_depth,
        "dropped_no_pose": no_pose,
        "imu_invalid": imu_invalid,
    }


def frame_range(
    entry: dict[str, Any],
    n_gt: int,
    synthetic: bool,
    frames: str | tuple[int, int] = "manifest",
    clamp: bool = True,
) -> tuple[int, int]:
    """Inclusive GT-frame range ``(start, end)`` to use: the manifest ``entry``'s (``frames="manifest"``,
    not for synthetic files), all (``"all"``) or an explicit tuple; ``clamp``: end limited to the file's
    ``n_gt``."""
    if isinstance(frames, tuple | list):
        start, end = int(frames[0]), int(frames[1])
    elif frames == "all" or synthetic:
        start, end = 0, n_gt - 1
    elif frames == "manifest":
        start, end = int(entry.get("start", 0)), int(entry.get("end", n_gt - 1))
    else:
        raise ValueError(f"frames must be 'manifest', 'all' or (start, end), got {frames!r}")
    return (start, min(end, n_gt - 1)) if clamp else (start, end)


def rectified_poses(
    t_pose: np.ndarray, T_world_raw: np.ndarray, t_frames: np.ndarray, T_cam_raw: np.ndarray
) -> np.ndarray:
    """Stored-camera poses (N,4,4) at ``t_frames``, relative to the first frame.

    ``T_world_cam = T_world_raw @ inv(T_cam_raw)`` (``T_cam_raw``: stored camera <- raw cam0, e.g. the
    rectification R); then ``T_cam0_cami = inv(T_w_cam0) @ T_w_cami``.
    """
    T = interpolate_poses(t_pose, T_world_raw, t_frames)
    return rebase(change_body_frame(T, T_cam_raw))


def clock_config(cfg: dict[str, Any]) -> dict[str, float]:
    """The manifest's ``mvsec.clock`` numbers over :data:`CLOCK_DEFAULTS`."""
    return {k: float((cfg.get("clock") or {}).get(k, v)) for k, v in CLOCK_DEFAULTS.items()}


def _imu_max_gap(cfg: dict[str, Any], source: str) -> float:
    return float(cfg["imu_max_gap_periods"]) / float(cfg["imu_rate_hz"][source])


@dataclass
class FramePlan:
    """Which source samples become the stored frames (see :mod:`.clocks`). Arrays have one row per frame."""

    clock: str
    frame_index: np.ndarray  # depth clock: depth_image_rect index; image clock: image index
    t: np.ndarray  # frame times (s)
    image_j: np.ndarray  # index into the camera's image dataset
    depth_j: np.ndarray  # index of the depth sample (depth_image_rect tick or scan); -1 = none
    depth_t: np.ndarray  # its stamp (s; = t where none)
    candidates: int
    dropped: dict[str, int]
    window_max_gap_s: float | None = None


def plan_depth_clock(
    idx: np.ndarray,
    t_gt: np.ndarray,
    t_img: np.ndarray,
    t_pose: np.ndarray,
    half_period: float,
    t_scans: np.ndarray | None,
) -> FramePlan:
    """Depth clock: every GT tick ``t_gt`` (indices ``idx``) with an image within ``half_period`` and a
    pose; depth = the tick itself, or (``t_scans`` given) the nearest scan within ``half_period`` (none:
    ``depth_j = -1``, an empty depth map, as before the image clock existed)."""
    img_j, has_img = nearest_within(t_img, t_gt, half_period)
    has_pose = inside_span(t_pose, t_gt)
    keep = has_img & has_pose
    t_f = t_gt[keep]
    if t_scans is None:
        depth_j, depth_t = idx[keep], t_f.copy()
    else:
        j, ok = nearest_within(t_scans, t_f, half_period)
        ts = t_scans[j] if len(t_scans) else t_f
        ok &= (ts == t_f) | inside_span(t_pose, ts)
        depth_j, depth_t = np.where(ok, j, -1), np.where(ok, ts, t_f)
    return FramePlan(
        clock="depth",
        frame_index=idx[keep],
        t=t_f,
        image_j=img_j[keep],
        depth_j=depth_j.astype(np.int64),
        depth_t=depth_t,
        candidates=len(idx),
        dropped={
            "no_image": int((~has_img).sum()),
            "no_depth": 0,
            "no_pose": int((has_img & ~has_pose).sum()),
        },
    )


def plan_image_clock(
    t_gt: np.ndarray,
    t_img: np.ndarray,
    t_pose: np.ndarray,
    src_t: np.ndarray,
    src_index: np.ndarray,
    tol: float,
    gap_periods: float,
) -> FramePlan:
    """Image clock: every image inside ``[t_gt[0], t_gt[-1]]`` at its own stamp, with the nearest depth
    sample (stamps ``src_t``, dataset indices ``src_index``) within ``tol`` s and a pose at both times."""
    cand = images_in_span(t_img, float(t_gt[0]), float(t_gt[-1]))
    t_c = t_img[cand]
    j, ok_d = nearest_within(src_t, t_c, tol)
    dt = src_t[j] if len(src_t) else t_c
    has_pose = inside_span(t_pose, t_c) & inside_span(t_pose, dt)
    keep = ok_d & has_pose
    return FramePlan(
        clock="image",
        frame_index=cand[keep],
        t=t_c[keep],
        image_j=cand[keep],
        depth_j=src_index[j[keep]].astype(np.int64) if len(src_t) else np.zeros(0, np.int64),
        depth_t=dt[keep],
        candidates=len(cand),
        dropped={"no_image": 0, "no_depth": int((~ok_d).sum()), "no_pose": int((ok_d & ~has_pose).sum())},
        window_max_gap_s=window_max_gap(t_c, gap_periods),
    )


def open_sequence(job: MvsecJob) -> SequencePlan:
    """Plan the store ``out/<dataset>/<sequence>.zarr``; raises ``MvsecError`` on bad input (nothing
    written; the files are closed again)."""
    root, sequence, width, height = job.root, job.sequence, job.width, job.height
    pose_source, imu, lidar, frames = job.pose_source, job.imu, job.lidar, job.frames
    cfg = job.config
    ck = clock_config(cfg)
    m, n_win, stride = job.imu_samples, job.window, job.stride
    half_period = 0.5 / float(cfg["frame_rate_hz"])
    scene = scene_of(sequence)
    calib = load_calibration(job.calib if job.calib is not None else find_calibration(root, scene), scene)
    cam = camera_setup(calib, job.camera, width, height, int(cfg["hood_rows_raw"][0]))
    T_ci = T_cam_imu(calib, cam, imu)
    T_c0_lidar = calib.T_cam0_lidar if lidar == "scans" else np.eye(4)
    if lidar == "depth_rect":
        cam0 = calib.cam("cam0")
        K_depth, T_rect0_c0 = cam0.P_rect[:, :3], cam0.R_rect4  # the frame depth_image_rect is in
    same_camera = cam.name == "davis"  # the stored camera is the camera of depth_image_rect

    seq = MvsecSequence.open(root, sequence)
    try:
        synthetic = bool(seq.attrs("data").get(SYNTH_ATTR, False))
        entry = cfg["sequences"].get(sequence, {})
        t_depth_all = seq.timestamps(DEPTH)
        n_gt_file = len(t_depth_all)
        start, end = frame_range(entry, n_gt_file, synthetic, frames)
        idx = np.arange(max(start, 0), end + 1, dtype=np.int64)
        if len(idx) == 0:
            req = frame_range(entry, n_gt_file, synthetic, frames, clamp=False)
            raise MvsecError(
                f"{seq.gt_path}: {DEPTH}: no depth frame within the frame range [{req[0]}, "
                f"{req[1]}] (the file has {n_gt_file} frames)"
            )
        t_gt = t_depth_all[idx]
        t_img = seq.timestamps(cam.image)
        t_pose, T_pose = seq.poses(pose_source)
        t_scans = seq.timestamps(SCANS) if lidar == "scans" else None
        in_span = images_in_span(t_img, float(t_gt[0]), float(t_gt[-1]))
        image_rate = median_rate_hz(t_img[in_span] if len(in_span) >= 2 else t_img)
        depth_rate = median_rate_hz(t_gt)
        choice = choose_clock(
            job.clock, image_rate, depth_rate, threshold=ck["auto_image_below"], has_depth_images=same_camera
        )
        log.info("%s %s: clock %s (%s)", DATASET, sequence, choice.clock, choice.reason)
        pose_ds = f"davis/left/{pose_source}"
        if choice.clock == "depth":
            plan = plan_depth_clock(idx, t_gt, t_img, t_pose, half_period, t_scans)
            if len(plan.t) == 0:
                raise MvsecError(
                    f"{seq.gt_path}: {DEPTH}: no depth frame within the time span of {cam.image} "
                    f"(±{half_period * 1e3:.0f} ms) and {pose_ds} "
                    f"(depth {t_gt[0]:.3f}..{t_gt[-1]:.3f} s, images {t_img[0]:.3f}..{t_img[-1]:.3f}"
                    f" s, poses {t_pose[0]:.3f}..{t_pose[-1]:.3f} s)"
                )
        else:
            tol = ck["depth_tolerance_s"]
            src_t, src_index = (t_gt, idx) if t_scans is None else (t_scans, np.arange(len(t_scans)))
            plan = plan_image_clock(t_gt, t_img, t_pose, src_t, src_index, tol, ck["window_gap_periods"])
            if len(plan.t) == 0:
                src = f"{seq.gt_path}: {DEPTH}" if t_scans is None else f"{seq.data_path}: {SCANS}"
                if plan.candidates == 0:
                    raise MvsecError(
                        f"{seq.path_of(cam.image)}: {cam.image}: no image within the time span of {DEPTH} "
                        f"({t_gt[0]:.3f}..{t_gt[-1]:.3f} s; images {t_img[0]:.3f}..{t_img[-1]:.3f} s)"
                    )
                if plan.dropped["no_depth"] == plan.candidates:
                    raise MvsecError(
                        f"{src}: no depth sample within ±{tol * 1e3:.0f} ms of any of the "
                        f"{plan.candidates} images of {cam.image}"
                    )
                raise MvsecError(
                    f"{seq.gt_path}: {pose_ds}: no pose covers a frame and its depth sample "
                    f"(images {t_img[in_span[0]]:.3f}..{t_img[in_span[-1]]:.3f} s, "
                    f"poses {t_pose[0]:.3f}..{t_pose[-1]:.3f} s)"
                )
        fidx, t_f, img_j = plan.frame_index, plan.t, plan.image_j
        N = len(fidx)
        T_w_c0 = interpolate_poses(t_pose, T_pose, t_f)
        pose = rebase(change_body_frame(T_w_c0, cam.T_cam_c0))
        # camera motion (raw cam0 at the depth sample -> raw cam0 at the frame time), identity where equal
        moving = (plan.depth_j >= 0) & (plan.depth_t != t_f)
        motion = np.repeat(np.eye(4)[None], N, axis=0)
        if moving.any():
            T_s = interpolate_poses(t_pose, T_pose, plan.depth_t[moving])
            motion[moving] = inverse(T_w_c0[moving]) @ T_s

        def T_dst_src(k: int) -> np.ndarray:
            """Stored camera at frame k <- the depth sample's frame (rectified cam0 or lidar) at its time."""
            if lidar == "scans":
                return cam.T_cam_c0 @ motion[k] @ T_c0_lidar if moving[k] else cam.T_cam_c0 @ T_c0_lidar
            if not moving[k] and same_camera:
                return np.eye(4)
            return cam.T_cam_c0 @ motion[k] @ inverse(T_rect0_c0)

        imu_t_src, imu_v_src = seq.imu(imu)
        imu_arr, imu_ts, imu_ok = resample_imu(imu_t_src, imu_v_src, t_f, m, _imu_max_gap(cfg, imu))
        has_depth = plan.depth_j >= 0
        offs = np.abs(plan.depth_t - t_f)[has_depth]
        window_rule = (
            f"{n_win} consecutive {DEPTH} ticks (no dropped tick)"
            if plan.clock == "depth"
            else f"{n_win} consecutive frames, no step > {ck['window_gap_periods']:g} x the median image "
            f"period ({(plan.window_max_gap_s or 0) * 1e3:.1f} ms)"
        )
        if lidar == "scans":
            motion_text = f"nearest {SCANS} scan moved rigidly to the frame time through the GT pose"
        elif plan.clock == "depth" and same_camera:
            motion_text = "none: the frame time is the depth tick"
        else:
            motion_text = (
                f"{DEPTH} of the nearest tick back-projected, moved to the frame time through the GT pose "
                "and projected into the stored camera (z-buffer, sub-pixel plane correction)"
            )
        cam_label = f"{cfg['camera']} (rectified)"
        if cam.name == "visensor":
            cam_label = "visensor/left (rectified" + (", rotated 180 deg)" if cam.rotated_180 else ")")
        attrs = {
            "source": "synthetic" if synthetic else "mvsec",
            "split": job.split,
            "camera": cam_label,
            "imu_source": "davis/left/imu" if imu == "davis" else "visensor/imu",
            "timestamp_source": f"{DEPTH}_ts" if plan.clock == "depth" else f"{cam.image}_ts",
            "pose_source": pose_ds,
            "lidar_source": DEPTH if lidar == "depth_rect" else SCANS,
            "window_length": n_win,
            "window_stride": stride,
            "hood_rows": list(cam.hood_rows),
            "hood_rows_raw": list(cfg["hood_rows_raw"]) if cam.name == "davis" else [],
            "frame_range": [int(start), int(end)],
            "gt_frames": int(len(idx)),
            "dropped_no_image": plan.dropped["no_image"],
            "dropped_no_pose": plan.dropped["no_pose"],
            "image_time_offset_max_s": float(np.max(np.abs(t_img[img_j] - t_f))),
            "rectified": True,
            "rectification": cam.rectification,
            "calibration": Path(calib.source.split(":")[0]).name
            + (":" + calib.source.split(":", 1)[1] if ":" in calib.source else ""),
            "source_files": [seq.data_path.name, seq.gt_path.name],
            "imu_max_gap_s": _imu_max_gap(cfg, imu),
            # -- frame clock (docs/mvsec.md section 3)
            "camera_name": cam.name,
            "image_source": cam.image,
            "camera_rotated_180": cam.rotated_180,
            "clock": plan.clock,
            "clock_rule": f"auto: image clock when the median image rate < {ck['auto_image_below']:g} x the "
            "depth rate, or for a camera without depth images (visensor); else depth clock",
            "image_rate_hz": image_rate,
            "depth_rate_hz": depth_rate,
            "frame_rate_hz": median_rate_hz(t_f),
            "window_rule": window_rule,
            "window_max_gap_s": plan.window_max_gap_s,
            "candidates": plan.candidates,
            "dropped_no_depth": plan.dropped["no_depth"],
            "depth_tolerance_s": ck["depth_tolerance_s"] if plan.clock == "image" else half_period,
            "depth_time_offset_max_s": float(offs.max()) if len(offs) else None,
            "depth_motion": motion_text,
        }
        if plan.clock == "depth":
            window = compute_window_starts(fidx, n_win, stride)
            gaps = int((np.diff(fidx) != 1).sum())
        else:
            gap = plan.window_max_gap_s or float("inf")
            window = compute_window_starts_by_time(t_f, n_win, stride, max_gap=gap)
            gaps = int((np.diff(t_f) > gap).sum())
    except BaseException:
        seq.close()
        raise

    def read_frame(k: int) -> tuple[np.ndarray, np.ndarray | None]:
        """The raw image of frame k and its depth sample (a depth image or scan points; None: none)."""
        raw = seq.read(cam.image, np.array([img_j[k]]))[0]
        j = int(plan.depth_j[k])
        if lidar == "depth_rect":
            return raw, seq.read(DEPTH, np.array([j]))[0]
        return raw, seq.scan_points(j) if j >= 0 else None

    def make_frame(k: int, raw: tuple[np.ndarray, np.ndarray | None]) -> tuple[np.ndarray, np.ndarray]:
        img, src = raw
        image = rectify_image(img, cam.map_x, cam.map_y)[..., None]
        if src is None:
            return image, np.zeros((height, width), dtype=np.float32)
        if lidar == "depth_rect":
            return image, reproject_depth(src, K_depth, T_dst_src(k), cam.K_out, (height, width))
        return image, scan_depth(src, T_dst_src(k), cam.K_out, width, height)

    def finish(lidar_returns: np.ndarray) -> dict[str, Any]:
        if not lidar_returns.any():
            src = f"{seq.gt_path}: {DEPTH}" if lidar == "depth_rect" else f"{seq.data_path}: {SCANS}"
            raise MvsecError(
                f"{src}: no valid depth (finite, > 0) in any of the {N} frames "
                f"{int(fidx[0])}..{int(fidx[-1])}"
            )
        if lidar == "scans":
            return {"scan_layout": seq.scan_layout or "xyzi", "scans_missing": int((~has_depth).sum())}
        return {}

    def after_commit(final: Path) -> None:
        cause = few_windows_cause(
            frames=N,
            windows=int(len(window)),
            window_length=n_win,
            clock=plan.clock,
            candidates=plan.candidates,
            dropped=plan.dropped,
            gaps=gaps,
            image_rate_hz=image_rate,
            depth_rate_hz=depth_rate,
            min_fraction=ck["min_window_fraction"],
        )
        if cause:
            warnings.warn(f"{final}: {cause}", FewWindowsWarning, stacklevel=2)

    return SequencePlan(
        n_frames=N,
        height=height,
        width=width,
        channels=1,
        imu_samples=m,
        attrs=attrs,
        table={
            "timestamp": t_f,
            "frame_index": fidx,
            "intrinsics": cam.K_out,
            "pose": pose,
            "imu": imu_arr,
            "imu_timestamp": imu_ts,
            "imu_valid": imu_ok,
            "T_cam_imu": T_ci,
            "window_start": window,
        },
        read_frame=read_frame,
        make_frame=make_frame,
        finish=finish,
        after_commit=after_commit,
        close=seq.close,
        info=_info(
            camera=cam.name,
            clock=plan.clock,
            frame_rate_hz=median_rate_hz(t_f),
            gt_frames=int(len(idx)),
            candidates=plan.candidates,
            no_image=plan.dropped["no_image"],
            no_depth=plan.dropped["no_depth"],
            no_pose=plan.dropped["no_pose"],
            imu_invalid=int((~imu_ok).sum()),
        ),
        desc=f"{DATASET} {sequence}",
    )


def describe_store(job: MvsecJob, store: ShardStore) -> SequenceResult:
    """The summary row of an already complete store."""
    a = store.attrs
    r = SequenceResult(
        DATASET,
        a["sequence"],
        a.get("split", job.split),
        frames=store.n_frames,
        windows=int(store.array("window_start").shape[0]),
        path=str(store.path),
        info=_info(
            camera=str(a.get("camera_name", "davis")),
            clock=str(a.get("clock", "depth")),
            frame_rate_hz=a.get("frame_rate_hz"),
            gt_frames=int(a.get("gt_frames", 0)),
            candidates=int(a.get("candidates", a.get("gt_frames", 0))),
            no_image=int(a.get("dropped_no_image", 0)),
            no_depth=int(a.get("dropped_no_depth", 0)),
            no_pose=int(a.get("dropped_no_pose", 0)),
            imu_invalid=0,
        ),
    )
    if (a.get("width"), a.get("height")) != (job.width, job.height):
        r.warnings.append(
            f"existing store is {a.get('width')}x{a.get('height')}, requested {job.width}x{job.height}"
        )
    return r


def select_sequences(root: str | Path, sequences: Sequence[str] | None, manifest: Manifest) -> list[str]:
    """Requested sequences (each must have both files), or every manifest sequence present in ``root``."""
    root = Path(root)
    if not root.is_dir():
        raise MvsecError(f"{root}: MVSEC root folder not found")
    present = find_sequences(root)
    if sequences:
        missing = [s for s in sequences if s not in present]
        if missing:
            raise MvsecError(
                f"{root / (missing[0] + '_data.hdf5')}: sequence {missing[0]} not found "
                f"(need <seq>_data.hdf5 and <seq>_gt.hdf5; present: {present or 'none'})"
            )
        return list(dict.fromkeys(sequences))
    known = [s for s in facts.sequences(manifest) if s in present]
    if not known:
        raise MvsecError(
            f"{root}: no manifest MVSEC sequence found (expected e.g. outdoor_day1_data.hdf5 "
            f"and outdoor_day1_gt.hdf5; present: {present or 'none'})"
        )
    return known


def plan_jobs(
    root: str | Path,
    out: str | Path,
    sequences: Sequence[str] | None = None,
    *,
    width: int | None = None,
    height: int | None = None,
    calib: str | Path | None = None,
    camera: str = "davis",
    clock: str = "auto",
    pose_source: str = "pose",
    imu: str | None = None,
    lidar: str | None = None,
    frames: str | tuple[int, int] = "manifest",
    overwrite: bool = False,
    manifest: Manifest | None = None,
) -> list[MvsecJob]:
    """One job per selected sequence, with the manifest's facts resolved into it.

    ``imu`` / ``lidar`` default to the camera's own (davis: ``davis``, ``depth_rect``; visensor:
    ``visensor``, ``scans``); the output size to the manifest's ``mvsec.cameras.<camera>.output_size``.
    """
    mf = manifest or load_manifest()
    if camera not in CAMERAS:
        raise ValueError(f"camera must be one of {CAMERAS}, got {camera!r}")
    if clock not in CLOCKS:
        raise ValueError(f"clock must be one of {CLOCKS}, got {clock!r}")
    imu = imu or DEFAULT_IMU[camera]
    lidar = lidar or DEFAULT_LIDAR[camera]
    if pose_source not in POSE_SOURCES:
        raise ValueError(f"pose_source must be one of {POSE_SOURCES}, got {pose_source!r}")
    if imu not in IMU_SOURCES:
        raise ValueError(f"imu must be one of {IMU_SOURCES}, got {imu!r}")
    if lidar not in LIDAR_SOURCES:
        raise ValueError(f"lidar must be one of {LIDAR_SOURCES}, got {lidar!r}")
    ow, oh = mf.output_size(DATASET, camera)
    width, height = int(width or ow), int(height or oh)
    if width < 8 or height < 8:
        raise ValueError(f"output size {width}x{height} too small")
    d = mf.defaults()
    return [
        MvsecJob(
            sequence=s,
            split=mf.split_of(DATASET, s),
            out=str(out),
            overwrite=overwrite,
            root=str(root),
            width=width,
            height=height,
            calib=str(calib) if calib else None,
            camera=camera,
            clock=clock,
            pose_source=pose_source,
            imu=imu,
            lidar=lidar,
            frames=tuple(frames) if isinstance(frames, list | tuple) else frames,  # type: ignore[arg-type]
            window=d["window_length"],
            stride=d["window_stride"],
            imu_samples=d["imu_samples_per_interval"],
            config=mf.section(DATASET),
        )
        for s in select_sequences(root, sequences, mf)
    ]


def build_mvsec(
    root: str | Path,
    out: str | Path,
    sequences: Sequence[str] | None = None,
    width: int | None = None,
    height: int | None = None,
    *,
    calib: str | Path | None = None,
    camera: str = "davis",
    clock: str = "auto",
    pose_source: str = "pose",
    imu: str | None = None,
    lidar: str | None = None,
    frames: str | tuple[int, int] = "manifest",
    depth_model: str | Path | None = None,
    overwrite: bool = False,
    workers: int = 1,
    progress: bool = True,
    summary: bool = True,
    label_kwargs: dict[str, Any] | None = None,
    manifest: Manifest | None = None,
    allow_leakage: bool = False,
) -> list[SequenceResult]:
    """Build one store per sequence under ``out``; returns one result per sequence.

    ``camera``: ``davis`` (left DAVIS) or ``visensor`` (left VI-Sensor). ``clock``: ``auto``, ``image``
    or ``depth`` (:mod:`.clocks`). ``imu`` / ``lidar``: default the camera's own (see :func:`plan_jobs`).
    ``calib``: a camchain yaml or ``<scene>_calib.zip`` (default: found under ``root`` per scene).
    ``workers > 1`` builds sequences in parallel processes. A sequence whose input is bad is reported
    ``failed`` in the summary (nothing of it is written; the other sequences still build), then its error
    is raised (``MvsecError``; several: ``BuildError``). A sequence with windows for fewer than the
    manifest's ``min_window_fraction`` of its frames gets a ``FewWindowsWarning`` naming the cause (in the
    summary notes). ``depth_model``: TorchScript depth model that labels each built store after commit,
    with ``label_kwargs``. The split-leakage guard refuses jobs whose frames train inside a test range of the
    manifest or of a store in ``out`` (``allow_leakage``: warn).
    """
    mf = manifest or load_manifest()
    jobs = plan_jobs(
        root,
        out,
        sequences,
        width=width,
        height=height,
        calib=calib,
        camera=camera,
        clock=clock,
        pose_source=pose_source,
        imu=imu,
        lidar=lidar,
        frames=frames,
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
