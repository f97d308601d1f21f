"""KITTI raw -> one windowed zarr shard store per sequence (``selfodom-data build kitti``).

The dataset half of a build (the runner, :mod:`selfodom_data.build.runner`, owns the writer, its threads,
the commit): plan the jobs (:func:`plan_jobs`) and open one sequence (:func:`open_sequence`): open and
check the drive (:mod:`.reader`), keep the frames in the manifest range that have every sensor, compute
the frame table (timestamps, K, poses, IMU resampled by time with
:func:`~selfodom_data.imu_sync.resample_imu`, windows), then per frame: decode the PNG and the velodyne
scan (the runner's reader thread), project the scan at the source resolution
(:func:`~selfodom_data.projection.project_to_resized_depth`, KITTI/monodepth2 pixel convention) and resize
the image (``cv2.INTER_AREA``) and the depth to the output size. See ``docs/kitti.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from selfodom_data.build import Job, SequenceResult, run_build
from selfodom_data.datasets.base import SequencePlan
from selfodom_data.geometry import one_based_to_centre, scale_intrinsics
from selfodom_data.imu_sync import resample_imu
from selfodom_data.manifest import Manifest, load_manifest
from selfodom_data.projection import project_to_resized_depth
from selfodom_data.shards import ShardStore, compute_window_starts
from selfodom_data.shards.leakage import RawUse

from . import facts
from .facts import DATASET
from .poses import odometry_to_cam2, oxts_to_camera_poses
from .reader import (
    RAW_ROOT_TOKEN,
    DriveNotFoundError,
    ImageError,
    PoseFileError,
    find_drives,
    normalize_drive_name,
    open_drive,
    read_image,
    read_odometry_poses,
    read_velodyne,
)

#: Largest gap (s) between IMU samples inside an interval before it is marked invalid, per IMU source.
MAX_GAP = {"oxts_extract_100hz": 0.05, "oxts_sync_10hz": 0.25}
INTRINSICS_CONVENTION = (
    "pixel-centre: 0-based pixel (r, c) has its centre at (u, v) = (c, r); "
    "K = scale_intrinsics(P_rect_02[:, :3] with cx-1, cy-1, sx, sy)"
)
DEPTH_CONVENTION = (
    "camera z of image_02 (m), 0 = no return; velodyne -> P_rect_02 R_rect_00 T_velo_cam "
    "at source resolution, column floor(u+0.5)-1 (monodepth2), nearest wins; carried to the "
    "output by c' = floor((c+0.5) out/in), nearest wins"
)


@dataclass(frozen=True, kw_only=True)
class SequenceJob(Job):
    """Everything one worker needs to build one KITTI sequence (picklable)."""

    dataset: str = DATASET
    raw_root: str
    drive: str
    start: int | None
    end: int | None
    width: int
    height: int
    window: int
    stride: int
    imu_samples: int
    odometry_pose_file: str | None = None
    imu_max_gap: float | None = None

    def planned_use(self) -> RawUse | None:
        """The raw drive and the manifest range (``start``/``end``; None = from 0 / to the drive's end)."""
        label = f"{self.dataset}/{self.sequence} (to be built at {self.store})"
        end = math.inf if self.end is None else self.end
        return RawUse(label, self.split, str(self.drive), self.start or 0, end, planned=True)


# ------------------------------------------------------------------------------------------ planning
def plan_jobs(
    raw_root: str | Path,
    out: str | Path,
    *,
    sequences: Sequence[str] | None = None,
    drives: Sequence[str] | None = None,
    split: str | None = None,
    width: int | None = None,
    height: int | None = None,
    window: int | None = None,
    stride: int | None = None,
    imu_samples: int | None = None,
    odometry_poses: str | Path | None = None,
    overwrite: bool = False,
    imu_max_gap: float | None = None,
    manifest: Manifest | None = None,
) -> list[SequenceJob]:
    """Select what to build (see ``docs/kitti.md``): the manifest sequences and drives found under RAW_ROOT
    when nothing is selected; else ``sequences`` (manifest ids) and ``drives`` (any raw drive: its
    ``kitti.drives`` entry gives split and frame range, else all frames and split ``split`` or
    ``unassigned``; ``split`` overrides the entry's split)."""
    mf = manifest or load_manifest()
    root = Path(raw_root)
    found = {d.name for d in find_drives(root)}  # raises when RAW_ROOT has no drive
    dflt = mf.defaults()
    ow, oh = mf.output_size(DATASET)
    common: dict[str, Any] = dict(
        raw_root=str(root),
        out=str(out),
        width=int(width or ow),
        height=int(height or oh),
        window=int(window or dflt["window_length"]),
        stride=int(stride or dflt["window_stride"]),
        imu_samples=int(imu_samples or dflt["imu_samples_per_interval"]),
        overwrite=overwrite,
        imu_max_gap=imu_max_gap,
    )
    seqs = facts.sequences(mf)
    listed = facts.drives(mf)
    pose_dir = Path(odometry_poses) if odometry_poses else None
    if pose_dir is not None and not pose_dir.is_dir():
        raise PoseFileError(f"{pose_dir}: odometry poses folder not found")

    def seq_job(sid: str) -> SequenceJob:
        ks = seqs[sid]
        pf = str(pose_dir / f"{sid}.txt") if pose_dir is not None else None
        return SequenceJob(
            sequence=sid,
            drive=ks.drive,
            split=ks.split,
            start=ks.start,
            end=ks.end,
            odometry_pose_file=pf,
            **common,
        )

    def drive_job(name: str, split_override: str | None) -> SequenceJob:
        notes = (
            ("--odometry-poses ignored: a --drive is not an odometry sequence; pose from OXTS",)
            if pose_dir is not None
            else ()
        )
        entry = listed.get(name)
        sp = split_override or (entry.split if entry else "unassigned")
        return SequenceJob(
            sequence=name,
            drive=name,
            split=sp,
            start=entry.start if entry else None,
            end=entry.end if entry else None,
            notes=notes,
            **common,
        )

    jobs: list[SequenceJob] = []
    if not sequences and not drives:
        jobs = [seq_job(s) for s, ks in seqs.items() if ks.split != "excluded" and ks.drive in found]
        jobs += [drive_job(d, None) for d in listed if d in found]
        if not jobs:
            raise DriveNotFoundError(
                f"{root}: no manifest sequence or drive found (drives here: "
                f"{', '.join(sorted(found))}); pick one with --drive"
            )
    for s in sequences or []:
        sid = f"{int(s):02d}" if str(s).isdigit() else str(s)
        if sid not in seqs:
            raise DriveNotFoundError(
                f"sequence {s!r}: not a KITTI odometry sequence of the manifest ({', '.join(seqs)})"
            )
        ks = seqs[sid]
        if ks.split == "excluded":
            raise DriveNotFoundError(
                f"sequence {sid}: excluded in {mf.path.name} ({ks.drive}: raw drive not public)"
            )
        if ks.drive not in found:
            raise DriveNotFoundError(
                f"{root / ks.date / (ks.drive + '_sync')}: raw drive of sequence {sid} not found"
            )
        jobs.append(seq_job(sid))
    for d in drives or []:
        name = normalize_drive_name(d)
        if name not in found:
            raise DriveNotFoundError(f"{root / name[:10] / (name + '_sync')}: raw drive not found")
        jobs.append(drive_job(name, split))
    unique: dict[str, SequenceJob] = {}
    for j in jobs:
        unique.setdefault(j.sequence, j)  # the first request of a sequence wins
    return list(unique.values())


# -------------------------------------------------------------------------------------- one sequence
def open_sequence(job: SequenceJob) -> SequencePlan:
    """Plan one sequence store; raises a ``KittiInputError`` subclass for bad input (nothing written)."""
    import cv2

    st = {"projection": 0.0, "resize": 0.0, "setup": 0.0, "imu_pose": 0.0}

    def lap(name: str, t0: float) -> float:
        now = time.perf_counter()
        st[name] += now - t0
        return now

    notes = list(job.notes)
    t0 = time.perf_counter()
    drive = open_drive(job.raw_root, job.drive)
    frames, warnings = drive.select_frames(job.start, job.end)
    notes += warnings
    calib = drive.calib
    n = len(frames)
    W, H = job.width, job.height

    # frame clock, IMU and poses first: cheap, and they fail fast on bad input before any pixel work
    ts = drive.timestamps[frames]
    imu_t_all, imu_all, imu_source, w = drive.imu_series()
    notes += w
    max_gap = job.imu_max_gap if job.imu_max_gap is not None else MAX_GAP[imu_source]
    imu, imu_t, imu_valid = resample_imu(imu_t_all, imu_all, ts, job.imu_samples, max_gap)
    if n > 1 and not imu_valid.all():
        notes.append(
            f"{int((~imu_valid).sum())} of {n - 1} IMU intervals invalid "
            f"(outside the IMU span or a gap > {max_gap} s)"
        )
    T_cam_imu = calib.T_cam2_imu
    if job.odometry_pose_file:
        Tw0 = read_odometry_poses(job.odometry_pose_file)
        idx = frames - int(job.start or 0)
        if idx.max() >= len(Tw0):
            raise PoseFileError(
                f"{job.odometry_pose_file}: {len(Tw0)} poses, but raw frame "
                f"{int(frames.max())} needs line {int(idx.max()) + 1}"
            )
        pose, pose_source = odometry_to_cam2(Tw0[idx], calib.P_rect_02), "odometry_poses"
    else:
        pose, pose_source = oxts_to_camera_poses(drive.oxts_rows(frames), T_cam_imu), "oxts"
    windows = compute_window_starts(frames, job.window, job.stride)
    t0 = lap("imu_pose", t0)

    first = read_image(drive.image_files[int(frames[0])])
    Hs, Ws = first.shape[:2]
    if (Ws, Hs) != calib.image_size_02:
        notes.append(
            f"{drive.image_files[int(frames[0])]}: image is {Ws}x{Hs} but S_rect_02 says "
            f"{calib.image_size_02[0]}x{calib.image_size_02[1]}; using the image size"
        )
    sx, sy = W / Ws, H / Hs
    K = scale_intrinsics(one_based_to_centre(calib.K(2)), sx, sy)
    P_velo = calib.P_rect_02 @ calib.T_rect0_velo  # (3,4) velodyne -> image_02 pixels (monodepth2 P_velo2im)
    attrs = {
        "dataset": DATASET,
        "sequence": job.sequence,
        "source": f"{job.drive}_sync",
        "split": job.split,
        "camera": drive.camera,
        "height": H,
        "width": W,
        "imu_source": imu_source,
        "timestamp_source": drive.timestamp_source,
        "pose_source": pose_source,
        "window_length": job.window,
        "window_stride": job.stride,
        "imu_samples_per_interval": job.imu_samples,
        "raw_drive": job.drive,
        "frame_range": [int(frames[0]), int(frames[-1])],
        "manifest_range": [job.start, job.end],
        "source_size": [int(Ws), int(Hs)],
        "K_source": calib.K(2),
        "T_cam2_cam0": calib.T_camN_cam0(2),
        "P_rect_02": calib.P_rect_02,
        "intrinsics_convention": INTRINSICS_CONVENTION,
        "depth_convention": DEPTH_CONVENTION,
        "imu_max_gap_s": max_gap,
        "imu_columns": ["ax", "ay", "az", "wx", "wy", "wz"],
        "timestamp_clock": "POSIX seconds (local time as UTC)",
    }
    lap("setup", t0)

    def read_frame(k: int) -> tuple[np.ndarray, np.ndarray]:
        """Decode image and scan of stored frame k (cv2/numpy release the GIL: runs in a reader thread)."""
        f = int(frames[k])
        img = first if k == 0 else read_image(drive.image_files[f])
        if img.shape[:2] != (Hs, Ws):
            raise ImageError(
                f"{drive.image_files[f]}: image is {img.shape[1]}x{img.shape[0]}, the "
                f"drive's first frame is {Ws}x{Hs}"
            )
        return img, read_velodyne(drive.velo_files[f])

    def make_frame(k: int, raw: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        img, pts = raw
        t0 = time.perf_counter()
        # == resize_sparse_depth(project_to_depth(pts, P_velo, Hs, Ws), W, H), one scatter
        dep = project_to_resized_depth(pts, P_velo, Hs, Ws, H, W)
        t0 = lap("projection", t0)
        small = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
        lap("resize", t0)
        return small, dep

    info = _info(imu_source, pose_source, 0.0)
    info["imu_valid_fraction"] = float(imu_valid.mean()) if len(imu_valid) else 1.0

    def finish(lidar_returns: np.ndarray) -> dict[str, Any]:
        lidar_median = float(np.median(lidar_returns)) if n else 0.0
        info["lidar_points_median"] = lidar_median
        return {"warnings": list(notes), "lidar_pixels_median": lidar_median}

    return SequencePlan(
        n_frames=n,
        height=H,
        width=W,
        channels=3,
        imu_samples=job.imu_samples,
        attrs=attrs,
        table={
            "timestamp": ts,
            "frame_index": frames,
            "intrinsics": K,
            "pose": pose,
            "imu": imu,
            "imu_timestamp": imu_t,
            "imu_valid": imu_valid,
            "T_cam_imu": T_cam_imu,
            "window_start": windows,
        },
        read_frame=read_frame,
        make_frame=make_frame,
        finish=finish,
        info=info,
        # the store keeps "<raw root>/..." (its bytes must not depend on where the data lies); the summary
        # shows the path as the user can open it
        warnings=[w.replace(RAW_ROOT_TOKEN, str(job.raw_root)) for w in notes],
        stages=st,
    )


def describe_store(job: SequenceJob, store: ShardStore) -> SequenceResult:
    """The summary row of an already complete store (notes where it differs from the request)."""
    a = store.attrs
    res = SequenceResult(
        DATASET,
        job.sequence,
        a.get("split", job.split),
        frames=store.n_frames,
        windows=int(store.array("window_start").shape[0]),
        path=str(store.path),
        info=_info(
            a.get("imu_source", ""), a.get("pose_source", ""), float(a.get("lidar_pixels_median", 0.0))
        ),
    )
    want = {
        "width": job.width,
        "height": job.height,
        "window_length": job.window,
        "imu_samples_per_interval": job.imu_samples,
    }
    diff = [f"{k} {a.get(k)} != {v}" for k, v in want.items() if a.get(k) != v]
    if diff:
        res.warnings.append(f"existing store differs from the requested options ({', '.join(diff)})")
    return res


def _info(imu_source: str, pose_source: str, lidar_median: float) -> dict[str, Any]:
    return {"imu_source": imu_source, "pose_source": pose_source, "lidar_points_median": lidar_median}


# ------------------------------------------------------------------------------------------ the build
def build_kitti(
    raw_root: str | Path,
    out: str | Path,
    *,
    sequences: Sequence[str] | None = None,
    drives: Sequence[str] | None = None,
    split: str | None = None,
    width: int | None = None,
    height: int | None = None,
    window: int | None = None,
    stride: int | None = None,
    imu_samples: int | None = None,
    odometry_poses: str | Path | None = None,
    workers: int = 1,
    overwrite: bool = False,
    depth_model: str | Path | None = None,
    imu_max_gap: float | None = None,
    progress: bool = True,
    summary: bool = True,
    label_kwargs: dict[str, Any] | None = None,
    manifest: Manifest | None = None,
    allow_leakage: bool = False,
) -> list[SequenceResult]:
    """Build KITTI shard stores under ``out`` (``SHARDS/kitti/<sequence>.zarr`` + ``index.json``).

    Complete stores are skipped unless ``overwrite``. ``workers`` > 1 builds that many sequences at once,
    one process each. With ``depth_model`` (a TorchScript depth model) each built store is labelled
    afterwards with ``label_kwargs`` (``batch_size``, ``eps_mode``, ``min_points``, ``device``,
    ``output``). Prints a summary table (``summary``), then raises the sequence's error (one failure) or
    :class:`~selfodom_data.build.BuildError` (several). The split-leakage guard refuses jobs whose raw
    frames train inside a test range of the manifest or of a store in ``out`` (``allow_leakage``: warn).
    """
    mf = manifest or load_manifest()
    jobs = plan_jobs(
        raw_root,
        out,
        sequences=sequences,
        drives=drives,
        split=split,
        width=width,
        height=height,
        window=window,
        stride=stride,
        imu_samples=imu_samples,
        odometry_poses=odometry_poses,
        overwrite=overwrite,
        imu_max_gap=imu_max_gap,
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
